//! What the live control server costs on the frame path: relight fps of one offline run with no
//! server, with an idle page attached, and with clients flooding edits over HTTP and WebSocket.
//! Runs are interleaved (the machine is shared) and the medians and ratios are printed.
//! Run: `cargo bench --bench control_cost`.

#[path = "../tests/control/control_util.rs"]
mod control_util;

use control_util::{measure, recording, Client};

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path(), 900); // 90 steps of the 10 conditions
    let _ = measure(dir.path(), &rec, Client::NoServer, "warm");
    let plan = [Client::NoServer, Client::Idle, Client::Flood];
    let repeats = 5;
    let mut fps: Vec<(Client, f64)> = Vec::new();
    for (k, c) in plan.iter().cycle().take(repeats * plan.len()).enumerate() {
        let m = measure(dir.path(), &rec, *c, &format!("{c:?}-{k}"));
        println!(
            "control_cost {c:?} #{k}: {} frames, {:.1} fps, relight {:.3} ms/step, {} edit requests",
            m.frames, m.fps, m.relight_ms, m.requests
        );
        fps.push((*c, m.fps));
    }
    let median = |c: Client| {
        let mut v: Vec<f64> = fps.iter().filter(|r| r.0 == c).map(|r| r.1).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let none = median(Client::NoServer);
    println!("control_cost medians of {repeats} interleaved runs (90 steps, 32² px, 2 workers):");
    for c in plan {
        println!(
            "  {:<9} {:>7.1} fps  ({:+.1}% against no server)",
            format!("{c:?}"),
            median(c),
            100.0 * (median(c) / none - 1.0)
        );
    }
}
