//! The control page in headless Chromium (driven over WebDriver by `chromedriver`): it loads,
//! shows frames pushed over the WebSocket, a slider move changes the frames that follow (seen both
//! in the page's own image and in the server's), and a screenshot is saved as
//! `target/control-screenshot.png`. It needs Debian's `chromium` and `chromium-driver`, which a fresh
//! machine lacks, so it is `#[ignore]`d in the README's test command; `.ci/run` installs them, says
//! so, and runs it with `--ignored`, where a missing browser is a failure, never a pass.

use crate::control_util::*;
use relume::control::serve;
use serde_json::{json, Value};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const CHROMIUM: &str = "/usr/bin/chromium";
const DRIVER: &str = "/usr/bin/chromedriver";

struct Driver {
    child: Child,
    base: String,
    session: Option<String>,
}

impl Drop for Driver {
    fn drop(&mut self) {
        if let Some(s) = self.session.take() {
            let _ = agent().delete(&format!("{}/session/{s}", self.base)).call();
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn wd(d: &Driver, method: &str, path: &str, body: Value) -> Value {
    let url = format!("{}{path}", d.base);
    let a = agent();
    let mut r = match method {
        "GET" => a.get(&url).call().unwrap(),
        _ => a
            .post(&url)
            .header("content-type", "application/json")
            .send(body.to_string())
            .unwrap(),
    };
    let text = r.body_mut().read_to_string().unwrap();
    let v = json(&text);
    assert!(
        v["value"].get("error").is_none(),
        "webdriver {method} {path}: {text}"
    );
    v["value"].clone()
}

fn script(d: &Driver, js: &str) -> Value {
    let s = d.session.clone().unwrap();
    wd(
        d,
        "POST",
        &format!("/session/{s}/execute/sync"),
        json!({"script": js, "args": []}),
    )
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn b64decode(s: &str) -> Vec<u8> {
    let val = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    };
    let (mut out, mut acc, mut bits) = (Vec::new(), 0u32, 0);
    for v in s.bytes().filter_map(val) {
        acc = (acc << 6) | v;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    out
}

/// The mean sample of the page's current frame (drawn into a canvas), or -1 before one arrived.
const PAGE_FRAME_MEAN: &str = r#"
const img = document.getElementById('frame');
if (!img.naturalWidth) return -1;
const c = document.createElement('canvas');
c.width = img.naturalWidth; c.height = img.naturalHeight;
const g = c.getContext('2d');
g.drawImage(img, 0, 0);
const d = g.getImageData(0, 0, c.width, c.height).data;
let s = 0, n = 0;
for (let i = 0; i < d.length; i += 4) { s += d[i] + d[i + 1] + d[i + 2]; n += 3; }
return s / n;
"#;

#[test]
#[ignore = "needs chromium + chromium-driver (apt-get install -y chromium chromium-driver); .ci/run runs it with --ignored"]
fn a_slider_on_the_page_changes_the_frames_that_follow_needs_chromium() {
    assert!(
        Path::new(CHROMIUM).exists() && Path::new(DRIVER).exists(),
        "{CHROMIUM} or {DRIVER} is absent (apt-get install -y chromium chromium-driver)"
    );
    let st = state();
    let _fake = FakePipeline::start(st.clone());
    let srv = serve("127.0.0.1:0".parse().unwrap(), st.clone(), None).unwrap();
    let port = free_port();
    let profile = tempfile::tempdir().unwrap();
    let child = Command::new(DRIVER)
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut d = Driver {
        child,
        base: format!("http://127.0.0.1:{port}"),
        session: None,
    };
    assert!(
        wait_until(Duration::from_secs(20), || agent()
            .get(&format!("{}/status", d.base))
            .call()
            .is_ok()),
        "chromedriver did not start"
    );
    let caps = json!({"capabilities": {"alwaysMatch": {
        "browserName": "chrome",
        "goog:chromeOptions": {
            "binary": CHROMIUM,
            "args": ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                     "--disable-background-networking", "--disable-component-update", "--disable-sync",
                     "--disable-dev-shm-usage", "--window-size=1280,900",
                     format!("--user-data-dir={}", profile.path().display())]
        }
    }}});
    let v = wd(&d, "POST", "/session", caps);
    d.session = Some(v["sessionId"].as_str().unwrap().to_owned());
    let s = d.session.clone().unwrap();
    wd(
        &d,
        "POST",
        &format!("/session/{s}/url"),
        json!({"url": srv.url()}),
    );

    // the page connects, builds a slider per light and shows frames
    assert!(
        wait_until(Duration::from_secs(20), || {
            script(
            &d,
            "return window.relume && window.relume.frames > 2 && !!document.getElementById('scale-L0')"
        ) == json!(true)
        }),
        "no frames on the page"
    );
    let n_sliders = script(
        &d,
        "return document.querySelectorAll('#lights input[type=range]').length",
    );
    assert_eq!(
        n_sliders,
        json!(2 * st.lights.len()),
        "intensity + width per light"
    );
    let before_page = script(&d, PAGE_FRAME_MEAN).as_f64().unwrap();
    let before_srv = st.preview().unwrap().mean();

    // move the L0 and L1 intensity sliders to the top (as a user would: value + input event)
    script(
        &d,
        "for (const id of ['scale-L0', 'scale-L1']) { const el = document.getElementById(id); el.value = 3; el.dispatchEvent(new Event('input', {bubbles: true})); } return true;",
    );
    assert!(
        wait_until(Duration::from_secs(10), || st
            .edits()
            .iter()
            .any(|k| k.edit.to_string() == "light=L0:scale=3")),
        "the slider did not reach the server: {:?}",
        st.edits()
    );
    let v0 = st.edits_version();
    // the frames that follow are brighter, on the server and on the page
    let step_at_edit = st.last().unwrap().step;
    assert!(wait_until(Duration::from_secs(10), || st
        .preview()
        .is_some_and(
            |p| p.step > step_at_edit && p.mean() > before_srv + 2.0
        )));
    let mut after_page = 0.0;
    assert!(
        wait_until(Duration::from_secs(10), || {
            after_page = script(&d, PAGE_FRAME_MEAN).as_f64().unwrap();
            after_page > before_page + 2.0
        }),
        "page frame mean {before_page} → {after_page}"
    );
    println!(
        "page frame mean {before_page:.1} → {after_page:.1}; server {before_srv:.1} → {:.1}",
        st.preview().unwrap().mean()
    );
    assert!(v0 >= 1);
    let shot = wd(&d, "GET", &format!("/session/{s}/screenshot"), Value::Null);
    let png = b64decode(shot.as_str().unwrap());
    assert_eq!(&png[1..4], b"PNG");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/control-screenshot.png");
    std::fs::write(&path, &png).unwrap();
    println!("screenshot: {}", path.display());
}
