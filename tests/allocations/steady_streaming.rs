//! Steady streaming allocates no frames. A counting global allocator watches
//! `relume process` (plan built first, not counted; then the run) on a synthetic fast-form
//! recording, sliding demux, N = 20, 30 °/s EM spin, for the RGB path (Y4M 4:4:4 and EXR) and the
//! 4:2:0 detail form. Each is run at two lengths, and what the longer run allocates beyond the
//! shorter one is the steady state:
//! - image-sized allocations (≥ one f16 plane, larger than any EM-sized buffer of the fit at these
//!   sizes) must not grow with the run: frames are views of the memory map (zero-copy replay);
//!   relit frames, detail forms and encoded planes come from pools. The slack allowed is the
//!   run's buffers in flight, since a longer run may reach a higher high-water mark by timing;
//! - the rest must not depend on the image size: the same run at 4× the pixels allocates the same
//!   small bytes per step (within 10%, plus 64 bytes per rayon row job's scratch row), so nothing
//!   per pixel is allocated per step. What remains per step is the fit's (the rotating EM's
//!   resampled copy, its SH reconstruction, the least-squares problem: EM-sized, whatever the
//!   camera) and bookkeeping (coefficients, attributes); the test prints it. The EXR sink also
//!   allocates each frame's stored ZIP blocks (the `exr` crate's chunk writer takes them by
//!   value), bounded by the raw half-float frame.
//!
//! `RELUME_ALLOC_TRACE=1` prints the backtrace of every image-sized allocation (how the EXR
//! sink's per-block deflate state was found).

use relume::process::{Overrides, RunFile, RunPlan};
use relume_pipeline::recording::write_cycling;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

/// Counts allocations while `ON` is set: all of them, their bytes, and those of at least `LARGE`
/// bytes.
struct Counting;

static ON: AtomicBool = AtomicBool::new(false);
static LARGE: AtomicU64 = AtomicU64::new(u64::MAX);
static COUNT: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);
static BIG: AtomicU64 = AtomicU64::new(0);
static BIG_BYTES: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static IN: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count(size: usize) {
    if ON.load(Ordering::Relaxed) {
        COUNT.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(size as u64, Ordering::Relaxed);
        if size as u64 >= LARGE.load(Ordering::Relaxed) {
            BIG.fetch_add(1, Ordering::Relaxed);
            BIG_BYTES.fetch_add(size as u64, Ordering::Relaxed);
            if std::env::var_os("RELUME_ALLOC_TRACE").is_some() && !IN.with(|c| c.replace(true)) {
                eprintln!("BIG {size}\n{}", std::backtrace::Backtrace::force_capture());
                IN.with(|c| c.set(false));
            }
        }
    }
}

// SAFETY: forwards to the system allocator; the counters are atomics and allocate nothing.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count(l.size());
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        count(l.size());
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        count(new);
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static A: Counting = Counting;

/// One measured run at a time (the counters are global).
static SERIAL: Mutex<()> = Mutex::new(());

const WORKERS: u64 = 2;
const QUEUE: u64 = 4;

#[derive(Debug, Clone, Copy)]
struct Counts {
    steps: u64,
    allocs: u64,
    bytes: u64,
    big: u64,
    big_bytes: u64,
}

fn run(sink: &str, detail: bool, cycles: u64, (w, h): (usize, usize)) -> Counts {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let stage = relume::stage::load_stage("ls253").unwrap();
    let set = relume::sim::conditions::SetSpec::load("9+11")
        .unwrap()
        .build(&stage);
    let names: Vec<String> = set.conditions.iter().map(|c| c.name.clone()).collect();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    write_cycling(&rec, (w as u32, h as u32), names, cycles).unwrap();
    let out = match sink {
        "exr" => format!("exr:{}", dir.path().join("exr").display()),
        s => format!("{s}:{}", dir.path().join("o.y4m").display()),
    };
    let rf = dir.path().join("run.toml");
    std::fs::write(
        &rf,
        format!(
            "[source]\nrecording = {rec:?}\nform = \"fast\"\n[basis]\nstage = \"ls253\"\n\
             conditions = \"9+11\"\n[fit]\nmethod = \"paper\"\n[demux]\nmode = \"sliding\"\n\
             [env]\nspin_deg_per_s = 30.0\n[output]\nsink = \"{out}\"\nworkers = {WORKERS}\n\
             queue = {QUEUE}\ndetail_form = {detail}\n"
        ),
    )
    .unwrap();
    let plan = RunPlan::build(RunFile::load(&rf).unwrap(), &rf, &Overrides::default()).unwrap();
    // One f16 plane: every frame-sized buffer (a frame, a relit frame, a detail form's luma, an
    // encoded 8-bit frame of 1.5 B/px) is at least this large.
    LARGE.store((w * h * 2) as u64, Ordering::SeqCst);
    for c in [&COUNT, &BYTES, &BIG, &BIG_BYTES] {
        c.store(0, Ordering::SeqCst);
    }
    ON.store(true, Ordering::SeqCst);
    let outcome = plan.execute(Default::default());
    ON.store(false, Ordering::SeqCst);
    let outcome = outcome.unwrap();
    Counts {
        steps: outcome.summary.output_frames,
        allocs: COUNT.load(Ordering::SeqCst),
        bytes: BYTES.load(Ordering::SeqCst),
        big: BIG.load(Ordering::SeqCst),
        big_bytes: BIG_BYTES.load(Ordering::SeqCst),
    }
}

/// Steady-state small bytes per step, after checking that image-sized allocations did not grow.
fn steady(sink: &str, detail: bool, size: (usize, usize)) -> f64 {
    let short = run(sink, detail, 3, size);
    let long = run(sink, detail, 9, size);
    let extra_steps = long.steps - short.steps;
    assert!(extra_steps >= 100, "{short:?} {long:?}");
    let small = |c: &Counts| c.bytes - c.big_bytes;
    let per_step = small(&long).saturating_sub(small(&short)) as f64 / extra_steps as f64;
    let allocs = long.allocs.saturating_sub(short.allocs) as f64 / extra_steps as f64;
    eprintln!(
        "{sink} (detail form {detail}) at {size:?}: short {short:?}, long {long:?}; steady \
         state: {allocs:.1} allocations and {per_step:.0} small bytes per step, {} image-sized",
        long.big as i64 - short.big as i64
    );
    // Buffers in flight: each worker's step and output, the queues between stages, the demux
    // window of one step's 20 frames (views, but their detail forms are pooled).
    let in_flight = 2 * WORKERS + 2 * QUEUE + 20;
    assert!(
        long.big <= short.big + in_flight,
        "{sink}: image-sized allocations grew with the run: {} in {} steps, {} in {} steps",
        short.big,
        short.steps,
        long.big,
        long.steps
    );
    per_step
}

fn check(sink: &str, detail: bool) {
    let (w, h) = (256, 160);
    let small = steady(sink, detail, (w, h));
    let big = steady(sink, detail, (2 * w, 2 * h));
    // A rayon row job's scratch row grows with the width; at most one job per output row pair.
    let rows = 2.0 * h as f64;
    // The EXR sink allocates each frame's stored blocks (the `exr` crate's chunk writer takes
    // each block's bytes by value): at most the raw half-float frame, 6 bytes a pixel (a block
    // is stored raw when deflate does not shrink it), so up to 3 · 6 · w · h more at 4× pixels.
    let blocks = if sink == "exr" {
        3.0 * 6.0 * (w * h) as f64
    } else {
        0.0
    };
    assert!(
        big <= 1.1 * small + rows * 64.0 + blocks,
        "{sink}: small allocations per step grow with the image: {small:.0} B at {w}x{h}, \
         {big:.0} B at 4x the pixels"
    );
}

#[test]
fn rgb_path_to_y4m_allocates_no_frames_in_steady_state() {
    check("y4m", false);
}

#[test]
fn rgb_path_to_exr_allocates_no_frames_in_steady_state() {
    check("exr", false);
}

#[test]
fn detail_form_to_y4m420_allocates_no_frames_in_steady_state() {
    check("y4m420", true);
}
