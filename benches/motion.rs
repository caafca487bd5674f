//! Benchmark (issue 12): what motion compensation adds per output frame, N = 20 planar f16
//! photographs, at 256² and 1080p: the Horn–Schunck flow between two tracking frames (at full,
//! half or quarter resolution), moving it to the step's instant, and the compensated relight,
//! against the plain relight measured in the same run. Block demux computes one flow per output
//! frame; sliding demux one per tracking period (21 frames). Goal: at most 10 ms added per
//! output frame at 1080p on 2 cores (sliding, flow at reduced resolution).
//! Run: `cargo bench --bench motion`.

use relume::report::motion::cost_ms;

fn main() {
    let reps = 5;
    println!("rayon threads: {}", rayon::current_num_threads());
    println!(
        "{:>10} {:>5} {:>9} {:>9} {:>11} {:>9} {:>13} {:>15}",
        "size",
        "flow",
        "flow ms",
        "shift ms",
        "comp. ms",
        "plain ms",
        "added/block",
        "added/sliding"
    );
    for &(w, h, scale) in &[
        (256, 256, 1),
        (256, 256, 2),
        (1920, 1080, 2),
        (1920, 1080, 4),
    ] {
        let [f, sh, wr, pl] = cost_ms(w, h, scale, reps);
        println!(
            "{:>10} {:>5} {:>9.2} {:>9.2} {:>11.2} {:>9.2} {:>13.2} {:>15.2}",
            format!("{w}x{h}"),
            format!("1/{scale}"),
            f,
            sh,
            wr,
            pl,
            f + sh + wr - pl,
            f / 21.0 + sh + wr - pl
        );
    }
    println!("goal: added/sliding <= 10 ms at 1920x1080 (medians of {reps})");
}
