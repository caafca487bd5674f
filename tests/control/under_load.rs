//! The control server under load: a client flooding edits (HTTP and WebSocket) during an offline
//! run neither stalls nor drops frames and cannot grow memory without bound; the preview hook
//! stores at most one frame per interval. (The server's cost in fps: `cargo bench --bench control_cost`.)

use crate::control_util::*;
use relume_pipeline::image::{Image, Layout};
use std::time::Instant;

/// The server's cost in frames per second is a measurement, not a pass/fail property of a shared
/// machine: `cargo bench --bench control_cost` reports it (no server, an idle page, a flood).
#[test]
fn a_flooding_client_neither_stalls_nor_drops_frames_nor_grows_memory() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path(), 900); // 90 steps of the 10 conditions
                                          // warm-up (page cache, allocator), so the memory baseline is a steady state
    let _ = measure(dir.path(), &rec, Client::Flood, "warm");
    let rss0 = rss_kib();
    let mut requests = 0;
    for k in 0..3 {
        // `measure` asserts every step written, none dropped or skipped, and the accounting.
        let m = measure(dir.path(), &rec, Client::Flood, &format!("flood-{k}"));
        println!(
            "control flood {k}: {} frames, {} edit requests, relight {:.3} ms/step",
            m.frames, m.requests, m.relight_ms
        );
        requests += m.requests;
    }
    let rss1 = rss_kib();
    println!("control flood rss: {rss0} KiB → {rss1} KiB");
    assert!(requests > 100, "the flood ran: {requests} requests");
    // Budget: thousands of edit requests keep only the latest edits, so the resident set may not
    // grow by more than 64 MiB (the size of a few queued 1080p frames) over three runs.
    assert!(
        rss1 < rss0 + 64 * 1024,
        "memory bounded: {rss0} → {rss1} KiB"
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
    // Skipped offers are cheap because they do no work: the rate limit allows one downsample per
    // interval the burst spanned (plus the first), whatever the machine's speed.
    let made = st.previews_made.load(std::sync::atomic::Ordering::Relaxed);
    let allowed = 1
        + (burst * n as f64 / relume::control::state::PREVIEW_INTERVAL.as_secs_f64()).ceil() as u64;
    assert!(
        made <= allowed,
        "{made} previews made in a burst of {n} offers spanning {allowed} intervals"
    );
    // an older step never replaces a newer one
    std::thread::sleep(relume::control::state::PREVIEW_INTERVAL);
    st.offer_frame(3, &img);
    assert_eq!(st.preview().unwrap().step, n);
}
