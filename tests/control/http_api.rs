//! The control server's HTTP API over real loopback HTTP: status, the token check, validation
//! errors naming the field, the edit file, pause/rotation, the WebSocket, and an edit that changes
//! the next steps of a real `relume process` run (its weights/energies and its output frames).

use crate::control_util::*;
use relume::control::serve;
use relume::process::{build_and_run, LiveControls, Overrides, RunFile};
use std::sync::Arc;
use std::time::Duration;

fn local() -> std::net::SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

#[test]
fn status_lists_lights_edits_and_paused() {
    let st = state();
    let srv = serve(local(), st.clone(), None).unwrap();
    assert!(srv.addr().ip().is_loopback());
    assert_eq!(srv.token().len(), 32, "128-bit hex token");
    let (code, body) = get(&format!("http://{}/api/status", srv.addr()));
    assert_eq!(code, 200, "{body}");
    let v = json(&body);
    assert_eq!(v["lights"].as_array().unwrap().len(), st.lights.len());
    assert_eq!(v["lights"][0]["name"], "L0");
    assert_eq!(v["paused"], false);
    assert_eq!(v["edits"].as_array().unwrap().len(), 0);
    assert!(v["step"].is_null());
    // the page and the EM thumbnail are served
    let (code, page) = get(&format!("http://{}/", srv.addr()));
    assert_eq!(code, 200);
    assert!(page.contains("relume control") && page.contains("/ws?token="));
    let mut r = agent()
        .get(&format!("http://{}/api/em.png", srv.addr()))
        .call()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let png = r.body_mut().read_to_vec().unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn changes_need_the_token() {
    let st = state();
    let srv = serve(local(), st.clone(), Some("s3cret".into())).unwrap();
    let a = srv.addr();
    let body = r#"{"edits": ["light=L1:scale=0.5"]}"#;
    for path in ["/api/edits", "/api/pause", "/api/resume", "/api/rotation"] {
        let b = if path == "/api/edits" {
            body
        } else {
            r#"{"yaw_deg": 10}"#
        };
        let (code, resp) = post(&format!("http://{a}{path}"), None, b);
        assert_eq!(code, 401, "{path} without a token: {resp}");
        assert_eq!(json(&resp)["field"], "token");
        let (code, _) = post(&format!("http://{a}{path}"), Some("wrong"), b);
        assert_eq!(code, 401, "{path} with a wrong token");
    }
    assert_eq!(st.edits_version(), 0, "nothing changed");
    assert!(!st.paused());
    let (code, resp) = post(&format!("http://{a}/api/edits"), Some("s3cret"), body);
    assert_eq!(code, 200, "{resp}");
    let (code, resp) = post(&format!("http://{a}/api/edits?token=s3cret"), None, body);
    assert_eq!(code, 200, "?token= works too: {resp}");
    assert_eq!(st.edits_version(), 2);
    // reading needs no token
    assert_eq!(get(&format!("http://{a}/api/status")).0, 200);
    assert_eq!(get(&format!("http://{a}/api/edits/file")).0, 200);
}

#[test]
fn bad_requests_are_400_naming_the_field_and_change_nothing() {
    let st = state();
    let srv = serve(local(), st.clone(), None).unwrap();
    let (a, t) = (srv.addr(), srv.token().to_owned());
    let url = format!("http://{a}/api/edits");
    let ok = post(&url, Some(&t), r#"{"edits": ["light=L2:scale=0.25"]}"#);
    assert_eq!(ok.0, 200, "{}", ok.1);

    let (code, resp) = post(
        &url,
        Some(&t),
        r#"{"edits": ["light=L1:scale=0.5", "light=L1:scale=abc"]}"#,
    );
    assert_eq!(code, 400, "{resp}");
    let v = json(&resp);
    assert_eq!(v["field"], "edits[1]", "{resp}");
    assert!(v["token"].as_str().unwrap().contains("abc"), "{resp}");

    let (code, resp) = post(&url, Some(&t), r#"{"edits": ["light=L99:scale=1"]}"#);
    assert_eq!(code, 400);
    let v = json(&resp);
    assert_eq!(v["field"], "edits[0]");
    assert!(v["error"].as_str().unwrap().contains("L99"), "{resp}");

    let (code, resp) = post(
        &url,
        Some(&t),
        r#"{"edits": [{"light": "L1", "scale": 0.5, "widen": 0.2}]}"#,
    );
    assert_eq!(
        (code, json(&resp)["field"].clone()),
        (400, "edits[0]".into()),
        "{resp}"
    );

    let (code, resp) = post(
        &url,
        Some(&t),
        r#"{"edits": ["sh:scale=1", {"light": "L1", "scael": 0.5}]}"#,
    );
    let v = json(&resp);
    assert_eq!(
        (code, v["field"].clone()),
        (400, "edits[1]".into()),
        "{resp}"
    );
    assert!(
        v["error"].as_str().unwrap().contains("scael"),
        "the unknown key is named: {resp}"
    );

    let (code, resp) = post(&url, Some(&t), r#"{"edits": [42]}"#);
    assert_eq!(
        (code, json(&resp)["field"].clone()),
        (400, "edits[0]".into()),
        "{resp}"
    );

    let (code, resp) = post(&url, Some(&t), r#"{"edits": ["sh:scale=-1"]}"#);
    assert_eq!(
        (code, json(&resp)["field"].clone()),
        (400, "edits[0]".into()),
        "{resp}"
    );

    let (code, resp) = post(&url, Some(&t), r#"{"edit": []}"#);
    assert_eq!(code, 400);
    assert_eq!(json(&resp)["field"], "edit", "{resp}");

    let (code, resp) = post(&url, Some(&t), "not json");
    assert_eq!(
        (code, json(&resp)["field"].clone()),
        (400, "body".into()),
        "{resp}"
    );

    let many: Vec<String> = (0..300).map(|_| "\"sh:scale=1\"".to_owned()).collect();
    let (code, resp) = post(
        &url,
        Some(&t),
        &format!("{{\"edits\": [{}]}}", many.join(",")),
    );
    assert_eq!(
        (code, json(&resp)["field"].clone()),
        (400, "edits".into()),
        "{resp}"
    );

    let (code, resp) = post(
        &format!("http://{a}/api/rotation"),
        Some(&t),
        r#"{"yaw_deg": "east"}"#,
    );
    assert_eq!(code, 400, "{resp}");

    let huge = format!("{{\"edits\": [\"{}\"]}}", "x".repeat(200_000));
    let (code, _) = post(&url, Some(&t), &huge);
    assert_eq!(code, 413, "bodies are bounded");

    assert_eq!(
        st.edits_version(),
        1,
        "only the first request changed the edits"
    );
    let specs: Vec<String> = st.edits().iter().map(|k| k.edit.to_string()).collect();
    assert_eq!(specs, ["light=L2:scale=0.25"]);
}

#[test]
fn the_edit_file_replays_the_live_edits() {
    let st = state();
    let srv = serve(local(), st.clone(), None).unwrap();
    let (a, t) = (srv.addr(), srv.token().to_owned());
    let (code, resp) = post(
        &format!("http://{a}/api/edits"),
        Some(&t),
        r#"{"edits": ["light=L1:tint=1,0.8,0.6", {"light": "L0", "scale": 1.0, "t": 0.0}, {"light": "L0", "scale": 0.0, "t": 2.0}, "sh:scale=1.2"]}"#,
    );
    assert_eq!(code, 200, "{resp}");
    let (code, toml) = get(&format!("http://{a}/api/edits/file"));
    assert_eq!(code, 200);
    let f = relume::edits::EditFile::parse(&toml, std::path::Path::new("live.toml")).unwrap();
    assert_eq!(f, st.edit_file());
    assert_eq!(f.edits.len(), 4);
    assert_eq!(f.edits[2].t, Some(2.0));
    // the keyframed track is what the processor sees
    let live = st.controls.edits.read().unwrap().clone().unwrap();
    assert_eq!(live, f.track());
    let v = json(&get(&format!("http://{a}/api/status")).1);
    assert_eq!(v["edits"][0], "light=L1:tint=1,0.8,0.6");
    assert_eq!(v["edit_tables"][2]["t"], 2.0);
}

#[test]
fn pause_resume_and_rotation() {
    let st = state();
    let fake = FakePipeline::start(st.clone());
    let srv = serve(local(), st.clone(), None).unwrap();
    let (a, t) = (srv.addr(), srv.token().to_owned());
    assert!(wait_until(Duration::from_secs(5), || st.last().is_some()));
    assert_eq!(post(&format!("http://{a}/api/pause"), Some(&t), "").0, 200);
    assert!(
        st.paused()
            && st
                .controls
                .paused
                .load(std::sync::atomic::Ordering::Relaxed)
    );
    std::thread::sleep(Duration::from_millis(100));
    let s0 = st.last().unwrap().step;
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(st.last().unwrap().step, s0, "no step while paused");
    assert_eq!(
        json(&get(&format!("http://{a}/api/status")).1)["paused"],
        true
    );
    assert_eq!(post(&format!("http://{a}/api/resume"), Some(&t), "").0, 200);
    assert!(wait_until(Duration::from_secs(5), || st
        .last()
        .unwrap()
        .step
        > s0 + 3));
    let (code, resp) = post(
        &format!("http://{a}/api/rotation"),
        Some(&t),
        r#"{"yaw_deg": 390}"#,
    );
    assert_eq!(code, 200, "{resp}");
    assert_eq!(*st.yaw_override.read().unwrap(), Some(30.0));
    let v = json(&get(&format!("http://{a}/api/status")).1);
    assert_eq!(v["yaw_override"], 30.0);
    // fps comes from the step counter, sampled by the server (0 while paused, then ~30)
    let mut fps = 0.0;
    assert!(
        wait_until(Duration::from_secs(5), || {
            fps = json(&get(&format!("http://{a}/api/status")).1)["fps"]
                .as_f64()
                .unwrap();
            fps > 5.0
        }),
        "fps from the step counter: {fps} (value {})",
        v["fps"]
    );
    // the preview frame is served as PNG
    let r = agent()
        .get(&format!("http://{a}/api/frame.png"))
        .call()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(r.headers().get("x-relume-step").is_some());
    drop(fake);
}

#[test]
fn the_websocket_pushes_status_and_frames_and_takes_edits() {
    use tungstenite::Message;
    let st = state();
    let _fake = FakePipeline::start(st.clone());
    let srv = serve(local(), st.clone(), None).unwrap();
    let a = srv.addr();
    // without the token: read-only
    let (mut ro, _) = tungstenite::connect(format!("ws://{a}/ws")).unwrap();
    ro.send(Message::Text(r#"{"type":"pause"}"#.into()))
        .unwrap();
    let mut saw_401 = false;
    for _ in 0..50 {
        if let Message::Text(t) = ro.read().unwrap() {
            let v = json(t.as_str());
            if v["type"] == "error" {
                assert_eq!(v["status"], 401);
                saw_401 = true;
                break;
            }
        }
    }
    assert!(saw_401 && !st.paused());
    let (mut ws, _) = tungstenite::connect(format!("ws://{a}/ws?token={}", srv.token())).unwrap();
    ws.send(Message::Text(
        r#"{"type":"edits","edits":["light=L0:scale=0"]}"#.into(),
    ))
    .unwrap();
    let (mut status, mut frames, mut ack) = (0, 0, false);
    let mut zero_seen = false;
    for _ in 0..400 {
        match ws.read().unwrap() {
            Message::Text(t) => {
                let v = json(t.as_str());
                match v["type"].as_str() {
                    Some("status") => {
                        status += 1;
                        if ack && v["energies"][0][0] == 0.0 {
                            zero_seen = true;
                        }
                    }
                    Some("ack") => ack = true,
                    other => panic!("unexpected {other:?}: {t}"),
                }
            }
            Message::Binary(b) => {
                assert_eq!(&b[1..4], b"PNG");
                frames += 1;
            }
            _ => {}
        }
        if zero_seen && frames >= 2 && status >= 2 {
            break;
        }
    }
    assert!(ack, "edit acknowledged");
    assert!(zero_seen, "a pushed status shows the edited energy");
    assert!(frames >= 2, "frames pushed: {frames}");
    ws.send(Message::Text(
        r#"{"type":"edits","edits":["light=L0:bogus=1"]}"#.into(),
    ))
    .unwrap();
    loop {
        if let Message::Text(t) = ws.read().unwrap() {
            let v = json(t.as_str());
            if v["type"] == "error" {
                assert_eq!(
                    (v["status"].clone(), v["field"].clone()),
                    (400.into(), "edits[0]".into())
                );
                break;
            }
        }
    }
}

fn run_once(
    dir: &std::path::Path,
    rec: &std::path::Path,
    name: &str,
    before_resume: impl FnOnce(&str, &str),
) -> (relume::process::StepReport, f64, u64) {
    let out = dir.join(name);
    let rf = run_file(dir, rec, &out);
    let run = RunFile::load(&rf).unwrap();
    let controls = Arc::new(LiveControls::default());
    controls
        .paused
        .store(true, std::sync::atomic::Ordering::Relaxed);
    let ov = Overrides {
        controls: Some(controls.clone()),
        ..Default::default()
    };
    let st = Arc::new(relume::control::state_for_run(&run, &ov, controls.clone()).unwrap());
    let srv = serve(local(), st.clone(), None).unwrap();
    let (a, t) = (srv.addr().to_string(), srv.token().to_owned());
    let runner = {
        let rf = rf.clone();
        std::thread::spawn(move || build_and_run(run, &rf, &ov, Default::default()).unwrap())
    };
    std::thread::sleep(Duration::from_millis(200));
    assert!(st.last().is_none(), "paused before the first step");
    before_resume(&a, &t);
    assert_eq!(post(&format!("http://{a}/api/resume"), Some(&t), "").0, 200);
    let outcome = runner.join().unwrap();
    assert_eq!(outcome.summary.dropped_frames, 0);
    let last = st.last().unwrap();
    // the last written frame's mean
    let mut files: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let img = image::open(files.last().unwrap()).unwrap().to_rgb8();
    let mean = img.as_raw().iter().map(|&v| f64::from(v)).sum::<f64>() / img.as_raw().len() as f64;
    (last, mean, outcome.summary.output_frames)
}

#[test]
fn an_edit_changes_the_next_steps_of_a_real_run() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path(), 40); // 4 complete cycles of the 10 conditions
    let (base, base_mean, n0) = run_once(dir.path(), &rec, "base", |_, _| {});
    let (edited, edited_mean, n1) = run_once(dir.path(), &rec, "edited", |a, t| {
        let (code, resp) = post(
            &format!("http://{a}/api/edits"),
            Some(t),
            r#"{"edits": ["light=L0:scale=0", "light=L1:scale=0", "light=L2:scale=0", "light=L3:scale=0", "light=L4:scale=0", "light=L5:scale=0", "sh:scale=3"]}"#,
        );
        assert_eq!(code, 200, "{resp}");
    });
    assert_eq!(n0, n1);
    assert!(n0 >= 3, "{n0} steps");
    assert_eq!(base.step, edited.step);
    // The joint fit (the default) may give a light a negative energy: what matters is that L0
    // contributes before the edit.
    assert!(
        base.energies[0].iter().any(|&e| e != 0.0),
        "{:?}",
        base.energies
    );
    assert_eq!(
        edited.energies[0], [0.0; 3],
        "L0 removed from the next steps on"
    );
    assert!(
        (edited.weights[0] - 3.0 * base.weights[0]).abs() < 1e-9 * base.weights[0].abs().max(1.0),
        "SH weight tripled: {} vs {}",
        edited.weights[0],
        base.weights[0]
    );
    // Whether the frames get brighter or darker depends on how the fit split the EM between the
    // SH and the lights (the objective); that they change visibly does not.
    assert!(
        (edited_mean - base_mean).abs() > 1.0,
        "the output frames change: {base_mean} → {edited_mean}"
    );
}

#[test]
fn run_with_control_serves_a_real_run() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path(), 130);
    let rf = run_file(dir.path(), &rec, &dir.path().join("out"));
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let ov = Overrides {
        realtime: true, // ~2 s at the capture rate
        ..Default::default()
    };
    let runner =
        std::thread::spawn(move || relume::control::run_with_control(&rf, ov, &port.to_string()));
    let mut seen = serde_json::Value::Null;
    assert!(
        wait_until(Duration::from_secs(20), || {
            let Ok(mut r) = agent()
                .get(&format!("http://127.0.0.1:{port}/api/status"))
                .call()
            else {
                return false;
            };
            seen = json(&r.body_mut().read_to_string().unwrap());
            !seen["step"].is_null()
        }),
        "status of the running job: {seen}"
    );
    assert_eq!(seen["lights"].as_array().unwrap().len(), 6);
    assert!(seen["weights"].as_array().unwrap().len() >= 6, "{seen}");
    let (code, _) = post(
        &format!("http://127.0.0.1:{port}/api/edits"),
        None,
        r#"{"edits": []}"#,
    );
    assert_eq!(code, 401);
    runner.join().unwrap().unwrap();
    assert!(
        agent()
            .get(&format!("http://127.0.0.1:{port}/api/status"))
            .call()
            .is_err(),
        "the server stops with the run"
    );
}

/// A capture source's counts reach the status: the run hands its statistics to the live
/// controls, and the status reports frames decoded and lost, with a camera's losses by kind.
#[test]
fn the_status_reports_a_capture_sources_decoded_and_lost_frames() {
    // A 16-bit PNG take of one schedule period too many, frame 3 missing.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (w, h, period) = (8u32, 8u32, 21u64);
    for k in 0..3 * period {
        if k == 3 {
            continue;
        }
        let level: u16 = match k % period {
            0 | 1 => 60000,
            2..=9 => 30000,
            _ => 3000,
        };
        let img =
            image::ImageBuffer::<image::Rgb<u16>, _>::from_pixel(w, h, image::Rgb([level; 3]));
        img.save(d.join(format!("cam.{k:04}.png"))).unwrap();
    }
    let rf = d.join("run.toml");
    std::fs::write(
        &rf,
        format!(
            "[source]\nsequence = {:?}\nfps = 240.0\ntracking_period = 21\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nphase = \"tracking\"\n[fit]\nmethod = \"paper\"\n[output]\nsink = \"exr:{}\"\n",
            d.join("cam.%04d.png"),
            d.join("out").display()
        ),
    )
    .unwrap();
    let controls = Arc::new(LiveControls::default());
    let ov = Overrides {
        controls: Some(controls.clone()),
        ..Overrides::default()
    };
    let run = RunFile::load(&rf).unwrap();
    build_and_run(run, &rf, &ov, relume_pipeline::run::StopFlag::new()).unwrap();
    let st = relume::control::state::ControlState::new(controls.clone(), &[], true, Vec::new());
    let status = serde_json::to_value(st.status()).unwrap();
    let cap = &status["capture"];
    assert_eq!(cap["decoded"], 3 * period - 1, "{status}");
    assert_eq!(cap["lost"], 1, "the missing frame: {status}");
    assert!(cap["format"].as_str().unwrap().contains("PNG"), "{status}");
    // A camera's losses by kind are summed into `lost` and listed.
    let handle = controls.capture.read().unwrap().clone().unwrap();
    handle.lock().unwrap().dropped = vec![
        ("incomplete".into(), 4),
        ("underruns".into(), 2),
        ("missing packets".into(), 11),
    ];
    let status = serde_json::to_value(st.status()).unwrap();
    assert_eq!(status["capture"]["lost"], 1 + 4 + 2, "{status}");
    assert_eq!(status["capture"]["dropped"][2][1], 11, "{status}");
}
