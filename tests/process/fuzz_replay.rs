//! Stable-toolchain "never panic" replay of the `cargo fuzz` targets in `fuzz/`, so CI
//! exercises the same entry points without nightly: every seed in `fuzz/corpus/<target>/`, every
//! crash reproducer in `tests/data/envmaps/fuzzed/`, and a few thousand seeded random mutations of
//! the seeds go through
//!
//! * `exr`: `relume::envmap::io::load_exr_bytes`,
//! * `hdr`: `relume::envmap::io::load_hdr_bytes`,
//! * `manifest`: the recorded-stream manifest parser (`serde_json` into `Manifest`, then
//!   `relume_pipeline::recording::validate_manifest`), and `Recording::open` on a temp directory,
//! * `run_config`: `relume::process::RunFile::load` on a temp file.
//!
//! A panic fails the test with the target, the mutation number and the input written to a file.
//! Loaded maps must be finite and non-negative, as the loader promises.
//!
//! The corpus is regenerated with
//! `cargo test --release --test process -- --ignored regenerate_fuzz_corpus`.

use relume::envmap::io::{load_exr_bytes, load_hdr_bytes, LoadOptions, NonFinitePolicy};
use relume_pipeline::recording::{validate_manifest, Manifest, Recording};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn corpus(target: &str) -> Vec<Vec<u8>> {
    let mut v = Vec::new();
    let dirs = [
        root().join("fuzz/corpus").join(target),
        root().join("tests/data/envmaps/fuzzed").join(target),
    ];
    for d in dirs {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        let mut paths: Vec<PathBuf> = rd
            .map(|e| e.unwrap().path())
            .filter(|p| p.is_file())
            .collect();
        paths.sort();
        for p in paths {
            v.push(std::fs::read(&p).unwrap());
        }
    }
    v
}

// ---------------------------------------------------------------------------------------------
// The entry points (the fuzz targets call the same code).

fn check_map(
    r: Result<
        (relume::envmap::EnvMap, relume::envmap::io::LoadReport),
        relume::envmap::io::EnvError,
    >,
) -> bool {
    match r {
        Ok((m, _)) => {
            assert!(
                m.pixels()
                    .iter()
                    .flatten()
                    .all(|v| v.is_finite() && *v >= 0.0),
                "a loaded map holds a non-finite or negative sample"
            );
            true
        }
        Err(e) => {
            assert!(!e.to_string().is_empty());
            false
        }
    }
}

fn opts(b: &[u8]) -> LoadOptions {
    // The first byte picks the options, so both policies and both aspect rules are exercised.
    let k = b.last().copied().unwrap_or(0);
    LoadOptions {
        non_finite: if k & 1 == 0 {
            NonFinitePolicy::Reject
        } else {
            NonFinitePolicy::Zero
        },
        any_aspect: k & 2 != 0,
    }
}

fn exr(b: &[u8]) -> bool {
    check_map(load_exr_bytes(b, Path::new("fuzz.exr"), &opts(b)))
}

fn hdr(b: &[u8]) -> bool {
    check_map(load_hdr_bytes(b, Path::new("fuzz.hdr"), &opts(b)))
}

fn manifest(b: &[u8], dir: &Path) -> bool {
    let ok = match serde_json::from_slice::<Manifest>(b) {
        Ok(m) => validate_manifest(Path::new("manifest.json"), &m).is_ok(),
        Err(_) => false,
    };
    if ok {
        // A manifest that validates also goes through `Recording::open` (frame files missing or
        // short: an error naming the file, never a panic).
        std::fs::write(dir.join("manifest.json"), b).unwrap();
        let _ = Recording::open(dir).map(|r| r.len());
    }
    ok
}

fn run_config(b: &[u8], dir: &Path) -> bool {
    let p = dir.join("run.toml");
    std::fs::write(&p, b).unwrap();
    relume::process::RunFile::load(&p).is_ok()
}

// ---------------------------------------------------------------------------------------------
// Mutations.

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Tokens that break parsers of text formats: huge, negative, non-finite numbers, odd types.
const TOKENS: &[&[u8]] = &[
    b"-1",
    b"0",
    b"1e400",
    b"-0.0",
    b"nan",
    b"inf",
    b"18446744073709551616",
    b"4294967296",
    b"null",
    b"\"\"",
    b"[]",
    b"{}",
    b"true",
    b"\"../x\"",
    b"\xff\xfe",
    b"\n[x]\n",
    b"65504",
    b"1e-320",
];

fn mutate(seed: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = b.len();
        match rng.below(7) {
            0 if len > 0 => {
                let i = rng.below(len);
                b[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                b[i] = [0u8, 0xff, 0x7f, 0x80, 1, b'9'][rng.below(6)];
            }
            2 => b.truncate(rng.below(len + 1)),
            3 if len > 0 => {
                let i = rng.below(len);
                let n = rng.below(16.min(len - i) + 1);
                b.drain(i..i + n);
            }
            4 if len > 0 => {
                // Overwrite a run of digits (a number in a header or a text format) with a token.
                let i = rng.below(len);
                let j = (i..len).find(|&k| b[k].is_ascii_digit()).unwrap_or(i);
                let e = (j..len)
                    .find(|&k| !b[k].is_ascii_digit() && b[k] != b'.')
                    .unwrap_or(len);
                let t = TOKENS[rng.below(TOKENS.len())];
                b.splice(j..e, t.iter().copied());
            }
            5 if len > 0 => {
                let i = rng.below(len);
                let n = rng.below(64.min(len - i) + 1);
                let chunk: Vec<u8> = b[i..i + n].to_vec();
                let at = rng.below(len + 1);
                b.splice(at..at, chunk);
            }
            _ => {
                // Little-endian u32 of an interesting size at a random offset (EXR header fields).
                let v: u32 = [0, 1, 0x7fff_ffff, 0xffff_ffff, 1 << 20, 65535][rng.below(6)];
                if len >= 4 {
                    let i = rng.below(len - 3);
                    b[i..i + 4].copy_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    b
}

/// Runs `f` on every seed and `mutations` mutations; panics name the input, saved for replay.
fn replay(target: &str, mutations: usize, mut f: impl FnMut(&[u8]) -> bool) {
    let seeds = corpus(target);
    assert!(
        !seeds.is_empty(),
        "no corpus for {target}: regenerate it (see the module docs)"
    );
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ target.len() as u64);
    let (mut accepted, mut total) = (0usize, 0usize);
    let t0 = std::time::Instant::now();
    for i in 0..seeds.len() + mutations {
        let input = if i < seeds.len() {
            seeds[i].clone()
        } else {
            mutate(&seeds[rng.below(seeds.len())], &mut rng)
        };
        match catch_unwind(AssertUnwindSafe(|| f(&input))) {
            Ok(ok) => accepted += usize::from(ok),
            Err(_) => {
                let p = std::env::temp_dir().join(format!("relume-fuzz-{target}-{i}.bin"));
                std::fs::write(&p, &input).unwrap();
                panic!("{target}: input {i} panicked; saved to {} (copy it to tests/data/envmaps/fuzzed/{target}/)", p.display());
            }
        }
        total += 1;
    }
    eprintln!(
        "{target}: {total} inputs ({} seeds), {accepted} accepted, no panic, {:.2} s",
        seeds.len(),
        t0.elapsed().as_secs_f64()
    );
}

#[test]
fn fuzz_replay_exr_loader_never_panics() {
    replay("exr", 20_000, exr);
}

#[test]
fn fuzz_replay_hdr_loader_never_panics() {
    replay("hdr", 20_000, hdr);
}

#[test]
fn fuzz_replay_manifest_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    replay("manifest", 10_000, |b| manifest(b, dir.path()));
}

#[test]
fn fuzz_replay_run_config_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    replay("run_config", 2000, |b| run_config(b, dir.path()));
}

// ---------------------------------------------------------------------------------------------
// Corpus generator.

#[test]
#[ignore = "regenerates fuzz/corpus/ (run by hand after a format change)"]
fn regenerate_fuzz_corpus() {
    use relume::envmap::EnvMap;
    let c = root().join("fuzz/corpus");
    let put = |t: &str, n: &str, b: &[u8]| {
        let d = c.join(t);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join(n), b).unwrap();
    };
    // EXR: small valid maps (half ZIP, float ZIP) and the committed broken fixtures.
    let tmp = tempfile::tempdir().unwrap();
    let m = EnvMap::from_fn(16, 8, |d| [1.0 + d.y as f32, 0.5 + d.x as f32 * 0.4, 0.25]);
    for (name, half) in [("zip_half_16x8.exr", true), ("zip_float_16x8.exr", false)] {
        let p = tmp.path().join(name);
        relume::envmap::io::write_exr(&p, &m, half).unwrap();
        put("exr", name, &std::fs::read(&p).unwrap());
    }
    for e in std::fs::read_dir(root().join("tests/data/envmaps/invalid")).unwrap() {
        let p = e.unwrap().path();
        let b = std::fs::read(&p).unwrap();
        if b.len() <= 16 * 1024 {
            put("exr", &p.file_name().unwrap().to_string_lossy(), &b);
        }
    }
    // HDR: flat RGBE 16x8, and a new-style RLE one.
    let mut flat = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=1.0\n\n-Y 8 +X 16\n".to_vec();
    for i in 0..16 * 8 {
        flat.extend_from_slice(&[(i * 3) as u8, 100, 200, 128 + (i % 4) as u8]);
    }
    put("hdr", "flat_16x8.hdr", &flat);
    let (w, h) = (16usize, 8usize);
    let mut rle = format!("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {h} +X {w}\n").into_bytes();
    for _ in 0..h {
        rle.extend_from_slice(&[2, 2, 0, w as u8]);
        for ch in 0..4 {
            // One run of w equal bytes per channel.
            rle.extend_from_slice(&[128 + w as u8, if ch == 3 { 129 } else { 60 + ch as u8 }]);
        }
    }
    put("hdr", "rle_16x8.hdr", &rle);
    // Manifest: a small fast-only recording's manifest, labelled and with tracking frames.
    for (name, t) in [("labelled.json", None), ("tracking.json", Some(4u32))] {
        let d = tmp.path().join(name);
        let mut wr = relume_pipeline::RecordingWriter::create(
            &d,
            relume_pipeline::RecordingMeta {
                width: 4,
                height: 2,
                fps: 100.0,
                conditions: vec!["c0".into(), "c1".into(), "c2".into()],
                tracking_period: t,
                write_exr: false,
                write_fast: true,
            },
        )
        .unwrap();
        for i in 0..12u64 {
            let meta = relume_pipeline::FrameMeta {
                index: i,
                timestamp: i as f64 / 100.0,
                label: relume_pipeline::recording::schedule_label(i, 3, t),
            };
            let img =
                relume_pipeline::Image::<half::f16>::new(4, 2, relume_pipeline::Layout::Planar);
            wr.push(&meta, &img).unwrap();
        }
        wr.finish().unwrap();
        put(
            "manifest",
            name,
            &std::fs::read(d.join("manifest.json")).unwrap(),
        );
    }
    // Run config: the shipped example, a minimal one and one with every table.
    put(
        "run_config",
        "replay-test.toml",
        &std::fs::read(root().join("configs/runs/replay-test.toml")).unwrap(),
    );
    put(
        "run_config",
        "minimal.toml",
        b"[source]\nrecording = \"rec\"\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n",
    );
    put(
        "run_config",
        "full.toml",
        b"[source]\nrecording = \"rec\"\nrealtime = false\nform = \"auto\"\nstrip_labels = false\n\
          [demux]\nmode = \"sliding\"\npolicy = \"reuse\"\nphase = \"tracking\"\nmax_reuse_cycles = 2\n\
          [basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n\
          [env]\nyaw_deg = 30.0\nnon_finite = \"zero\"\nrotation = [{ t = 0.0, yaw_deg = 0.0 }, { t = 1.0, quaternion = [1.0, 0.0, 1.0, 0.0] }, { t = 2.0, axis = [1.0, 0.0, 0.0], angle_deg = 90.0 }]\n\
          [fit]\nobjective = \"diffuse\"\nw_max = 2.0\nwork_width = 32\ntemporal = \"smoother\"\nlambda = 0.5\n\
          [output]\nsink = \"y4m:-\"\nmode = \"offline\"\nworkers = 1\nqueue = 8\ntone_map = \"reinhard\"\nexposure = -1.0\nresume = false\n",
    );
}
