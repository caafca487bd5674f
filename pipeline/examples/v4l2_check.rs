//! Checks a `v4l2_grab` directory (no device needed). Prints one JSON line; exits 1 when the check
//! fails, 0 when it passes.
//!
//! ```text
//! v4l2_check exact --grab DIR --reference REF.yuyv --width W --height H --frames K [--prime N]
//! v4l2_check psnr  --grab DIR (--offline PNGDIR | --reference REF.yuyv) [--prime N] [--min-db 40]
//! ```
//!
//! `exact`: the grab holds every one of the K fed frames once, in order, each byte-for-byte the
//! YUYV the loopback sink encoded (`REF.yuyv` from `v4l2_feed --encode-only`), at the expected
//! size and fourcc, with monotonic timestamps. The driver numbers writes: a frame with sequence s
//! is fed frame s - N (the first N writes were priming copies).
//!
//! `psnr`: every grabbed frame (decoded to 8-bit sRGB) is matched to one frame of an offline run
//! of the same job (`PNGDIR/frame.%06d.png`, encoded to YUYV as the sink would and decoded the
//! same way), in increasing order, maximising the total PSNR; passes when every matched PSNR is at
//! least `--min-db` and at least one frame was grabbed. `--reference` takes the offline frames
//! from a YUYV file instead; `--prime N` ignores grabbed frames with a driver sequence below N.

#[path = "v4l2_util/mod.rs"]
mod util;

use serde_json::json;
use std::path::Path;

fn main() {
    let a = util::Args::parse(
        "v4l2_check",
        "exact|psnr --grab DIR [--reference REF.yuyv --width W --height H --frames K --prime N] \
         [--offline PNGDIR | --reference REF.yuyv] [--min-db DB]",
        &[],
    );
    let r = match a.positional.first().map(String::as_str) {
        Some("exact") => exact(&a),
        Some("psnr") => psnr(&a),
        _ => Err("first argument: exact or psnr".into()),
    };
    match r {
        Ok((v, ok)) => {
            println!("{v}");
            std::process::exit(if ok { 0 } else { 1 });
        }
        Err(e) => {
            println!("{}", json!({ "error": e }));
            util::die("v4l2_check", &e)
        }
    }
}

fn exact(a: &util::Args) -> Result<(serde_json::Value, bool), String> {
    let (idx, data) = util::read_grab(Path::new(a.req("grab")))?;
    let (w, h): (usize, usize) = (a.num("width", 0), a.num("height", 0));
    let k: usize = a.num("frames", 0);
    let prime: u32 = a.num("prime", 0);
    let rp = a.req("reference");
    let reference = std::fs::read(rp).map_err(|e| format!("{rp}: {e}"))?;
    let fb = w * h * 2;
    if fb == 0 || reference.len() != k * fb {
        return Err(format!(
            "{rp}: {} bytes, not {k} frames of {w}x{h} YUYV",
            reference.len()
        ));
    }
    let size_ok = idx.width == w && idx.height == h && idx.fourcc == "YUYV";
    let mut seen = vec![0u32; k];
    let (mut primed, mut matched, mut mismatched, mut extra, mut out_of_order) = (0, 0, 0, 0, 0);
    let mut first_bad: Option<serde_json::Value> = None;
    let mut last_j: Option<usize> = None;
    // Frames equal to some reference frame regardless of sequence (diagnoses numbering surprises).
    let mut content_matched = 0;
    for (n, f) in idx.frames.iter().enumerate() {
        let got = &data[n * idx.frame_bytes()..][..idx.frame_bytes()];
        if size_ok && reference.chunks_exact(fb).any(|r| r == got) {
            content_matched += 1;
        }
        if f.sequence < prime {
            primed += 1;
            continue;
        }
        let j = (f.sequence - prime) as usize;
        if j >= k {
            extra += 1;
            continue;
        }
        if last_j.is_some_and(|l| j <= l) {
            out_of_order += 1;
        }
        last_j = Some(j);
        seen[j] += 1;
        let want = &reference[j * fb..][..fb];
        if size_ok && got == want {
            matched += 1;
        } else {
            mismatched += 1;
            if first_bad.is_none() {
                let diff = if size_ok {
                    got.iter().zip(want).filter(|(x, y)| x != y).count()
                } else {
                    got.len()
                };
                first_bad = Some(json!({"frame": j, "sequence": f.sequence, "bytes_differ": diff}));
            }
        }
    }
    let missing = seen.iter().filter(|&&c| c == 0).count();
    let duplicated = seen.iter().filter(|&&c| c > 1).count();
    let ts_monotonic = idx
        .frames
        .windows(2)
        .all(|p| p[1].timestamp >= p[0].timestamp && p[1].index > p[0].index);
    let ok = size_ok
        && k > 0
        && matched == k
        && mismatched == 0
        && missing == 0
        && duplicated == 0
        && out_of_order == 0
        && ts_monotonic
        && idx.short_buffers == 0;
    Ok((
        json!({
            "ok": ok,
            "width": idx.width, "height": idx.height, "fourcc": idx.fourcc,
            "bytesperline": idx.bytesperline,
            "expected": {"width": w, "height": h, "fourcc": "YUYV", "frames": k},
            "grabbed": idx.frames.len(), "primed": primed, "bit_exact": matched,
            "mismatched": mismatched, "missing": missing, "duplicated": duplicated,
            "extra": extra, "out_of_order": out_of_order, "content_matched": content_matched,
            "timestamps_monotonic": ts_monotonic, "short_buffers": idx.short_buffers,
            "first_mismatch": first_bad,
        }),
        ok,
    ))
}

fn psnr(a: &util::Args) -> Result<(serde_json::Value, bool), String> {
    let (idx, data) = util::read_grab(Path::new(a.req("grab")))?;
    let min_db: f64 = a.num("min-db", 40.0);
    let prime: u32 = a.num("prime", 0);
    let mut offline = Vec::new();
    let (mut yuyv, mut rgb) = (Vec::new(), Vec::new());
    let mut files = Vec::new();
    if let Some(rp) = a.opt("reference") {
        // Frames as the sink encoded them (v4l2_feed --reference), decoded as the grab is.
        let r = std::fs::read(rp).map_err(|e| format!("{rp}: {e}"))?;
        for f in r.chunks_exact(idx.frame_bytes()) {
            util::yuyv_to_rgb8(f, &mut rgb);
            offline.push(rgb.clone());
        }
    } else {
        let dir = Path::new(a.req("offline"));
        files = std::fs::read_dir(dir)
            .map_err(|e| format!("{}: {e}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "png"))
            .collect();
        files.sort();
    }
    for p in &files {
        let img = image::open(p)
            .map_err(|e| format!("{}: {e}", p.display()))?
            .to_rgb8();
        if (img.width() as usize, img.height() as usize) != (idx.width, idx.height) {
            return Err(format!(
                "{}: {}x{}, the grab is {}x{}",
                p.display(),
                img.width(),
                img.height(),
                idx.width,
                idx.height
            ));
        }
        // What the sink would have sent for this frame, decoded as the grab is.
        util::rgb8_to_yuyv(img.as_raw(), &mut yuyv);
        util::yuyv_to_rgb8(&yuyv, &mut rgb);
        offline.push(rgb.clone());
    }
    let grabbed: Vec<Vec<u8>> = (0..idx.frames.len())
        .filter(|&n| idx.frames[n].sequence >= prime)
        .map(|n| {
            let mut o = Vec::new();
            util::yuyv_to_rgb8(&data[n * idx.frame_bytes()..][..idx.frame_bytes()], &mut o);
            o
        })
        .collect();
    let (g, o) = (grabbed.len(), offline.len());
    if g == 0 || o < g {
        let v = json!({"ok": false, "grabbed": g, "offline": o,
                       "why": "no frames grabbed, or more grabbed than the offline run made"});
        return Ok((v, false));
    }
    // Monotone assignment grabbed i → offline m(i), m strictly increasing, maximising total PSNR.
    // Grabbed i can only go to offline i ..= i + (o - g): only those PSNRs are computed.
    let neg = f64::NEG_INFINITY;
    let p: Vec<Vec<f64>> = grabbed
        .iter()
        .enumerate()
        .map(|(i, x)| {
            (0..o)
                .map(|j| {
                    if j >= i && j <= i + (o - g) {
                        util::psnr8(x, &offline[j])
                    } else {
                        neg
                    }
                })
                .collect()
        })
        .collect();
    // best[i][j]: best total for grabbed 0..=i with grabbed i matched to offline j.
    let mut best = vec![vec![neg; o]; g];
    let mut from = vec![vec![usize::MAX; o]; g];
    for j in 0..o {
        best[0][j] = p[0][j];
    }
    for i in 1..g {
        let (mut run_best, mut run_arg) = (neg, usize::MAX);
        for j in 0..o {
            if j > 0 && best[i - 1][j - 1] > run_best {
                run_best = best[i - 1][j - 1];
                run_arg = j - 1;
            }
            if run_best > neg {
                best[i][j] = run_best + p[i][j];
                from[i][j] = run_arg;
            }
        }
    }
    let mut j = (0..o)
        .max_by(|&x, &y| best[g - 1][x].total_cmp(&best[g - 1][y]))
        .unwrap_or(0);
    let mut m = vec![0; g];
    for i in (0..g).rev() {
        m[i] = j;
        j = from[i][j];
    }
    let per: Vec<f64> = (0..g)
        .map(|i| (p[i][m[i]] * 100.0).round() / 100.0)
        .collect();
    let min = per.iter().copied().fold(f64::INFINITY, f64::min);
    let mean = per.iter().sum::<f64>() / g as f64;
    let ok = min >= min_db;
    Ok((
        json!({
            "ok": ok, "grabbed": g, "offline": o, "offline_unmatched": o - g, "min_db": min, "mean_db": (mean * 100.0).round() / 100.0,
            "threshold_db": min_db, "matched_to": m, "psnr_db": per,
            "width": idx.width, "height": idx.height,
        }),
        ok,
    ))
}
