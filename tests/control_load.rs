//! The control server under load: a client flooding edits (HTTP and WebSocket) during an offline
//! run neither stalls nor drops frames and cannot grow memory without bound; and the cost of the
//! server on the frame path, measured as relight fps with no server, an idle client and a flood.

mod control_util;

use control_util::*;
use relume::control::serve;
use relume::control::state::ControlState;
use relume::process::{build_and_run, LiveControls, Overrides, RunFile};
use relume_pipeline::image::{Image, Layout};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Clone, Copy, PartialEq, Debug)]
enum Client {
    NoServer,
    Idle,
    Flood,
}

struct Measured {
    fps: f64,
    relight_ms: f64,
    frames: u64,
    requests: u64,
}

fn measure(dir: &std::path::Path, rec: &std::path::Path, client: Client, tag: &str) -> Measured {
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

#[test]
fn a_flooding_client_neither_stalls_nor_drops_frames_and_the_server_costs_little() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path(), 900); // 90 steps of the 10 conditions
                                          // warm-up (page cache, allocator)
    let _ = measure(dir.path(), &rec, Client::NoServer, "warm");
    let rss0 = rss_kib();
    let mut rows = Vec::new();
    // interleaved repeats: the machine is shared, so compare medians
    let plan = [Client::NoServer, Client::Idle, Client::Flood];
    for (k, c) in plan.iter().cycle().take(3 * plan.len()).enumerate() {
        let (c, tag) = (*c, format!("{c:?}-{k}"));
        let m = measure(dir.path(), &rec, c, &tag);
        println!(
            "control-cost {tag:>12}: {:>4} frames, {:>7.1} fps, relight {:.3} ms/step, {} edit requests",
            m.frames, m.fps, m.relight_ms, m.requests
        );
        rows.push((c, m));
    }
    let rss1 = rss_kib();
    println!("control-cost rss: {} KiB → {} KiB", rss0, rss1);
    let flood_requests: u64 = rows
        .iter()
        .filter(|r| r.0 == Client::Flood)
        .map(|r| r.1.requests)
        .sum();
    assert!(
        flood_requests > 100,
        "the flood ran: {flood_requests} requests"
    );
    // Thousands of edit requests leave no trace beyond the latest value.
    assert!(
        rss1 < rss0 + 64 * 1024,
        "memory bounded: {rss0} → {rss1} KiB"
    );
    let median = |c: Client| {
        let mut v: Vec<f64> = rows.iter().filter(|r| r.0 == c).map(|r| r.1.fps).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (none, idle, flood) = (
        median(Client::NoServer),
        median(Client::Idle),
        median(Client::Flood),
    );
    println!(
        "control-cost median fps: no server {none:.1}, idle client {idle:.1} ({:+.1}%), flooding client {flood:.1} ({:+.1}%)",
        100.0 * (idle / none - 1.0),
        100.0 * (flood / none - 1.0)
    );
    // Not stalled: on two shared cores the flooding clients themselves compete for CPU, so only a
    // gross slowdown fails (the printed numbers are the measurement).
    assert!(
        flood > none * 0.2,
        "flood {flood:.1} fps vs no server {none:.1} fps"
    );
}

#[test]
fn the_preview_hook_is_cheap_and_holds_one_frame() {
    let st = state();
    let mut img = Image::<f32>::new(512, 512, Layout::Planar);
    img.fill(0.5);
    // a burst: most calls fall inside the preview interval and return at once
    let t = Instant::now();
    let n = 20_000u64;
    for s in 0..n {
        st.offer_frame(s, &img);
    }
    let burst = t.elapsed().as_secs_f64() / n as f64;
    // one full downsample (what happens at most every PREVIEW_INTERVAL)
    std::thread::sleep(relume::control::state::PREVIEW_INTERVAL);
    let t = Instant::now();
    st.offer_frame(n, &img);
    let one = t.elapsed().as_secs_f64();
    println!(
        "control-cost preview: {:.3} µs per skipped offer, {:.3} ms per stored 512² → {}² frame",
        burst * 1e6,
        one * 1e3,
        relume::control::state::PREVIEW_MAX_SIDE
    );
    let p = st.preview().unwrap();
    assert_eq!(p.step, n);
    assert!(
        p.width <= relume::control::state::PREVIEW_MAX_SIDE
            && p.height <= relume::control::state::PREVIEW_MAX_SIDE
    );
    assert!(burst < 50e-6, "skipped offers are cheap: {burst}");
    // an older step never replaces a newer one
    std::thread::sleep(relume::control::state::PREVIEW_INTERVAL);
    st.offer_frame(3, &img);
    assert_eq!(st.preview().unwrap().step, n);
}
