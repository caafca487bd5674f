//! Benchmark (issue 12): what motion compensation adds per output frame, N = 20 planar f16
//! photographs, at 256² and 1080p: the Horn–Schunck flow between two tracking frames (at full,
//! half or quarter resolution), moving it to the step's instant, the warps of the reference
//! warp (one photograph to the newest tracking frame, the relit frame to the step) and the
//! direct compensated relight, against the plain relight measured in the same run. Sliding
//! demux computes one flow per tracking period (21 frames) and, with the reference warp, warps
//! each photograph about twice; block demux one flow and N photo warps per output frame.
//! Goal: at most 10 ms added per output frame at 1080p on 2 cores (sliding, flow at reduced
//! resolution). Run: `cargo bench --bench motion`.

use relume::report::motion::cost_ms;

fn main() {
    let reps = 5;
    println!("rayon threads: {}", rayon::current_num_threads());
    println!(
        "{:>10} {:>5} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} | {:>10} {:>10} {:>10} {:>10}",
        "size",
        "flow",
        "flow",
        "upsamp",
        "inst.grd",
        "inst.px",
        "photo",
        "batch",
        "relit",
        "direct",
        "plain",
        "ref/slid",
        "dir/slid",
        "ref/block",
        "dir/block"
    );
    for &(w, h, scale) in &[
        (256, 256, 1),
        (256, 256, 2),
        (1920, 1080, 2),
        (1920, 1080, 4),
        (1920, 1080, 8),
    ] {
        let c = cost_ms(w, h, scale, reps);
        println!(
            "{:>10} {:>5} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} | {:>10.2} {:>10.2} {:>10.2} {:>10.2}",
            format!("{w}x{h}"),
            format!("1/{scale}"),
            c.flow,
            c.upsample,
            c.shift_grid,
            c.shift_full,
            c.photo_warp,
            c.photo_batch,
            c.out_warp,
            c.direct,
            c.plain,
            c.reference_sliding(),
            c.direct_sliding(),
            c.reference_block(),
            c.direct_block()
        );
    }
    println!("ms, medians of {reps}; columns after | are the added ms per output frame (sums of the parts)");
    println!("goal: ref/slid (the default warp, sliding) <= 10 ms at 1920x1080");
}
