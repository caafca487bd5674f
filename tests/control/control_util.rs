//! Shared helpers of the control-server tests: a tiny recorded capture and run file, a real
//! pipeline run in a thread, a fake pipeline that renders edits into frames, and blocking HTTP.

#![allow(dead_code)]

use relume::control::serve;
use relume::control::state::ControlState;
use relume::edits::EditSet;
use relume::lights::LocalLight;
use relume::process::{build_and_run, Overrides, RunFile};
use relume::process::{LiveControls, StepReport};
use relume_pipeline::image::{Image, Layout};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The stage and condition set of every test recording.
pub const STAGE: &str = "ls156";
pub const CONDITIONS: &str = "4+6";

/// Writes a 32×32 recording of the sphere with `frames` frames (fast form only) into `dir/rec`.
pub fn recording(dir: &Path, frames: u64) -> PathBuf {
    let mut scene = relume::sim::scene::Scene::load("sphere").unwrap();
    scene.camera.width = 32;
    scene.camera.height = 32;
    let stage = relume::stage::load_stage(STAGE).unwrap();
    let set = relume::sim::conditions::SetSpec::load(CONDITIONS)
        .unwrap()
        .build(&stage);
    let spec = relume::sim::capture::CaptureSpec {
        frames,
        fps: 60.0,
        write_exr: false,
        ..Default::default()
    };
    let rec = dir.join("rec");
    relume::sim::capture::write_capture(&scene, &stage, &set, &spec, &rec).unwrap();
    rec
}

/// A run file replaying `rec` into a PNG sequence in `out`.
pub fn run_file(dir: &Path, rec: &Path, out: &Path) -> PathBuf {
    let p = dir.join("run.toml");
    std::fs::write(
        &p,
        format!(
            "[source]\nrecording = {rec:?}\n\n[basis]\nstage = \"{STAGE}\"\nconditions = \"{CONDITIONS}\"\n\n\
             [env]\nspin_deg_per_s = 90.0\n\n[fit]\ntemporal = \"causal\"\n\n\
             [output]\nsink = \"png:{}\"\nmode = \"offline\"\nworkers = 2\nqueue = 4\n",
            out.display()
        ),
    )
    .unwrap();
    p
}

/// The lights of the test condition set and whether it has an SH weight.
pub fn lights() -> (Vec<LocalLight>, bool) {
    let stage = relume::stage::load_stage(STAGE).unwrap();
    let set = relume::sim::conditions::SetSpec::load(CONDITIONS)
        .unwrap()
        .build(&stage);
    (set.lights.clone(), set.sh_order.is_some())
}

/// Control state for the test condition set, with no edits.
pub fn state() -> Arc<ControlState> {
    let (l, sh) = lights();
    let mut s = ControlState::new(Arc::new(LiveControls::default()), &l, sh, Vec::new());
    s.set_em(&relume::method::procedural_em(128));
    Arc::new(s)
}

/// A stand-in for the pipeline: ~30 steps/s, each a 64×64 frame whose left band shows the SH
/// weight and whose tile `i` shows light `i`'s edited energy, with the live edits applied exactly
/// as the relight processor applies them.
pub struct FakePipeline {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FakePipeline {
    pub fn start(state: Arc<ControlState>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (lights, has_sh) = lights();
        let s2 = stop.clone();
        let thread = std::thread::spawn(move || {
            let n = lights.len();
            let mut step = 0u64;
            while !s2.load(Ordering::Relaxed) {
                if state.paused() {
                    std::thread::sleep(Duration::from_millis(5));
                    continue;
                }
                let t = step as f64 / 30.0;
                let edits = state
                    .controls
                    .edits
                    .read()
                    .unwrap()
                    .as_ref()
                    .map(|tr| tr.at(t))
                    .unwrap_or_else(|| EditSet::new(Vec::new()));
                let mut x = vec![0.5; n + usize::from(has_sh)];
                let mut en = vec![[0.25; 3]; n];
                edits
                    .apply_to_fit(&lights, &mut x, &mut en, has_sh)
                    .unwrap();
                let mut img = Image::<f32>::new(64, 64, Layout::Planar);
                for y in 0..64 {
                    for xx in 0..64 {
                        let v = if xx < 16 {
                            [x[0] as f32 * 0.5; 3]
                        } else {
                            let i = ((y / 16) * 3 + (xx - 16) / 16).min(n - 1);
                            let e = en[i];
                            [e[0] as f32, e[1] as f32, e[2] as f32]
                        };
                        img.set(xx, y, v);
                    }
                }
                state.offer_frame(step, &img);
                *state.controls.last.lock().unwrap() = Some(StepReport {
                    step,
                    t,
                    weights: x,
                    energies: en,
                    rotation: [1.0, 0.0, 0.0, 0.0],
                });
                step += 1;
                std::thread::sleep(Duration::from_millis(33));
            }
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for FakePipeline {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A blocking client that returns every status instead of failing on 4xx.
pub fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(20)))
        .build()
        .into()
}

/// `(status, body)` of a GET.
pub fn get(url: &str) -> (u16, String) {
    let mut r = agent().get(url).call().unwrap();
    let code = r.status().as_u16();
    (code, r.body_mut().read_to_string().unwrap_or_default())
}

/// `(status, body)` of a POST with a JSON body and an optional bearer token.
pub fn post(url: &str, token: Option<&str>, body: &str) -> (u16, String) {
    post_with(&agent(), url, token, body)
}

/// As [`post`] with a given agent (keeps the connection alive when reused).
pub fn post_with(a: &ureq::Agent, url: &str, token: Option<&str>, body: &str) -> (u16, String) {
    let mut req = a.post(url).header("content-type", "application/json");
    if let Some(t) = token {
        req = req.header("authorization", &format!("Bearer {t}"));
    }
    let mut r = req.send(body).unwrap();
    let code = r.status().as_u16();
    (code, r.body_mut().read_to_string().unwrap_or_default())
}

/// Parses JSON.
pub fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("not JSON ({e}): {s}"))
}

/// Polls `f` until it is true or `timeout` passes.
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t = std::time::Instant::now();
    while t.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    f()
}

/// The resident set size of this process, KiB (Linux).
pub fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

// ---------------------------------------------------------------------------------------------
// The server under load (`under_load`, benches/control_cost.rs).

/// Who talks to the control server during a run.
#[derive(Clone, Copy, PartialEq, Debug)]
pub enum Client {
    NoServer,
    Idle,
    Flood,
}

/// What one run measured.
pub struct Measured {
    pub fps: f64,
    pub relight_ms: f64,
    pub frames: u64,
    pub requests: u64,
}

/// One offline run of `rec` with `client` attached (none, an idle page, or a flood of edits over
/// HTTP and WebSocket); asserts that no frame was dropped or skipped and the accounting holds.
pub fn measure(
    dir: &std::path::Path,
    rec: &std::path::Path,
    client: Client,
    tag: &str,
) -> Measured {
    let out = dir.join(tag);
    let rf = run_file(dir, rec, &out);
    let run = RunFile::load(&rf).unwrap();
    let controls = Arc::new(LiveControls::default());
    let ov = Overrides {
        controls: Some(controls.clone()),
        ..Default::default()
    };
    let st: Arc<ControlState> =
        Arc::new(relume::control::state_for_run(&run, &ov, controls.clone()).unwrap());
    let srv = (client != Client::NoServer)
        .then(|| serve("127.0.0.1:0".parse().unwrap(), st.clone(), None).unwrap());
    let done = Arc::new(AtomicBool::new(false));
    let requests = Arc::new(AtomicU64::new(0));
    let mut clients = Vec::new();
    if let Some(srv) = &srv {
        let (a, t) = (srv.addr(), srv.token().to_owned());
        // an idle page: a WebSocket that only receives
        let d = done.clone();
        clients.push(std::thread::spawn(move || {
            let (mut ws, _) = tungstenite::connect(format!("ws://{a}/ws?token={t}")).unwrap();
            if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_ref() {
                s.set_read_timeout(Some(Duration::from_millis(100)))
                    .unwrap();
            }
            while !d.load(Ordering::Relaxed) {
                let _ = ws.read();
            }
        }));
        if client == Client::Flood {
            let t = srv.token().to_owned();
            for k in 0..2 {
                let (d, n, t) = (done.clone(), requests.clone(), t.clone());
                clients.push(std::thread::spawn(move || {
                    let ag = agent();
                    let url = format!("http://{a}/api/edits");
                    let mut i = 0u64;
                    while !d.load(Ordering::Relaxed) {
                        let s = (i % 100) as f64 / 50.0;
                        let body = if i.is_multiple_of(7) {
                            r#"{"edits": ["light=L1:scale=oops"]}"#.to_owned()
                        } else {
                            format!(
                                r#"{{"edits": ["light=L{}:scale={s}", "sh:scale=1.1"]}}"#,
                                (i + k) % 6
                            )
                        };
                        let (code, _) = post_with(&ag, &url, Some(&t), &body);
                        assert!(code == 200 || code == 400);
                        n.fetch_add(1, Ordering::Relaxed);
                        i += 1;
                    }
                }));
            }
            // and a WebSocket client sending edits as fast as it can
            let (d, n, t) = (done.clone(), requests.clone(), t.clone());
            clients.push(std::thread::spawn(move || {
                let (mut ws, _) = tungstenite::connect(format!("ws://{a}/ws?token={t}")).unwrap();
                let mut i = 0u64;
                while !d.load(Ordering::Relaxed) {
                    let msg = format!(
                        r#"{{"type":"edits","edits":["light=L{}:scale={}"]}}"#,
                        i % 6,
                        (i % 10) as f64 / 5.0
                    );
                    if ws.send(tungstenite::Message::Text(msg.into())).is_err() {
                        break;
                    }
                    let _ = ws.read(); // an ack, a status or a frame
                    n.fetch_add(1, Ordering::Relaxed);
                    i += 1;
                }
            }));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let t0 = Instant::now();
    let outcome = build_and_run(run, &rf, &ov, Default::default()).unwrap();
    let wall = t0.elapsed().as_secs_f64();
    done.store(true, Ordering::Relaxed);
    for c in clients {
        c.join().unwrap();
    }
    let s = &outcome.summary;
    s.check_accounting().unwrap();
    assert_eq!(s.dropped_frames, 0, "{client:?}: no frame dropped");
    assert_eq!(s.skipped_steps, 0, "{client:?}: no step skipped");
    assert_eq!(
        s.output_frames, s.time_steps,
        "{client:?}: every step written"
    );
    drop(srv);
    Measured {
        fps: s.output_frames as f64 / wall,
        relight_ms: s.metrics.stage("relight").map_or(0.0, |r| r.mean_ms),
        frames: s.output_frames,
        requests: requests.load(Ordering::Relaxed),
    }
}
