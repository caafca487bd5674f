//! The CLI robustness harness: a fixture of small valid inputs made with the real
//! binary, a seeded generator of mutated commands and files, and a runner that executes each case
//! under a time limit and an address-space cap and classifies how it ended.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The slowest a case may take before it counts as a hang. Every base command below finishes in
/// well under a second on the 2-core machine; a case that needs more than this is doing work the
/// input should have been refused for (or is stuck).
pub const CASE_TIME_LIMIT: Duration = Duration::from_secs(60);

/// Address-space cap of each run (KiB, `ulimit -v`): 6 GiB. The fixture's inputs are tiny, so
/// any case near this is an unbounded allocation, which then aborts and fails the case instead
/// of taking the machine's memory.
pub const ADDRESS_SPACE_KIB: u64 = 6 * 1024 * 1024;

/// A small deterministic generator (SplitMix64).
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    pub fn pick<'a, T>(&mut self, v: &'a [T]) -> &'a T {
        &v[self.below(v.len())]
    }
    pub fn chance(&mut self, p: f64) -> bool {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_relume")
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_owned()
}

/// Small valid inputs for every subcommand, made once per test run.
pub struct Fixture {
    pub root: PathBuf,
    pub scene: PathBuf,
    pub em_exr: PathBuf,
    pub em_hdr: PathBuf,
    pub photos: PathBuf,
    pub rec: PathBuf,
    pub run_text: String,
    pub edits: PathBuf,
    pub lights: PathBuf,
    pub stage: PathBuf,
    pub conditions: PathBuf,
}

fn must(args: &[&str]) {
    let o = Command::new(bin()).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "fixture: relume {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A 32×16 Radiance HDR in flat (uncompressed) RGBE scanlines: a grey sky and one bright pixel.
fn write_hdr(path: &Path) {
    let (w, h) = (32usize, 16usize);
    let mut b = format!("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {h} +X {w}\n").into_bytes();
    for i in 0..w * h {
        b.extend_from_slice(if i == 37 {
            &[128, 128, 128, 140]
        } else {
            &[128, 140, 160, 128]
        });
    }
    std::fs::write(path, b).unwrap();
}

impl Fixture {
    pub fn build(root: &Path) -> Self {
        let text = std::fs::read_to_string(repo().join("configs/scenes/sphere.toml"))
            .unwrap()
            .replace("width = 256", "width = 12")
            .replace("height = 256", "height = 12");
        let scene = root.join("scene.toml");
        std::fs::write(&scene, text).unwrap();
        let em = relume::envmap::EnvMap::from_pixels(
            32,
            16,
            (0..512)
                .map(|i| {
                    if i == 70 {
                        [400.0, 380.0, 300.0]
                    } else {
                        [0.3, 0.4, 0.6]
                    }
                })
                .collect(),
        );
        let em_exr = root.join("em.exr");
        relume::envmap::io::write_exr(&em_exr, &em, true).unwrap();
        let em_hdr = root.join("em.hdr");
        write_hdr(&em_hdr);
        let photos = root.join("photos");
        must(&[
            "simulate",
            "--scene",
            &s(&scene),
            "--stage",
            "ls156",
            "--conditions",
            "4+6",
            "--out",
            &s(&photos),
        ]);
        let rec = root.join("rec");
        must(&[
            "capture",
            "--scene",
            &s(&scene),
            "--stage",
            "ls156",
            "--conditions",
            "4+6",
            "--out",
            &s(&rec),
            "--frames",
            "40",
            "--fps",
            "200",
        ]);
        let run_text = format!(
            "[source]\nrecording = \"{}\"\n\n[basis]\nstage = \"ls156\"\nconditions = \"4+6\"\n\n\
             [demux]\nmode = \"block\"\npolicy = \"skip\"\nphase = \"labels\"\n\n[env]\nspin_deg_per_s = 90.0\n\n\
             [fit]\ntemporal = \"causal\"\nlambda = 1.0\n\n[output]\nsink = \"exr:out\"\nmode = \"offline\"\nworkers = 2\nqueue = 4\n",
            s(&rec)
        );
        let edits = root.join("edits.toml");
        std::fs::copy(repo().join("configs/edits/example.toml"), &edits).unwrap();
        let lights = root.join("lights.toml");
        std::fs::copy(repo().join("configs/lights/hemisphere-11.toml"), &lights).unwrap();
        let stage = root.join("stage.toml");
        std::fs::copy(repo().join("configs/stages/ls156.toml"), &stage).unwrap();
        let conditions = root.join("conditions.toml");
        std::fs::copy(
            repo().join("configs/conditions/budget_4_6.toml"),
            &conditions,
        )
        .unwrap();
        let fx = Self {
            root: root.to_owned(),
            scene,
            em_exr,
            em_hdr,
            photos,
            rec,
            run_text,
            edits,
            lights,
            stage,
            conditions,
        };
        // The base of every family must succeed, or the mutations test nothing.
        for (name, case) in fx.bases(&root.join("base")) {
            let out = execute(&case);
            assert!(
                matches!(out.end, End::Exit(0)),
                "base {name}: {}",
                out.detail()
            );
        }
        fx
    }

    /// One valid, cheap command per family (`dir` is the case's own folder).
    fn bases(&self, dir: &Path) -> Vec<(&'static str, Case)> {
        std::fs::create_dir_all(dir).unwrap();
        let run = dir.join("run.toml");
        std::fs::write(&run, &self.run_text).unwrap();
        let out = s(&dir.join("out"));
        let c = |args: Vec<String>| Case {
            args,
            dir: dir.to_owned(),
            what: String::new(),
        };
        let v = |a: &[&str]| a.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        vec![
            (
                "fit",
                c(v(&["fit", "--env", &s(&self.em_exr), "--work-width", "32"])),
            ),
            (
                "fit-hdr",
                c(v(&[
                    "fit",
                    "--env",
                    &s(&self.em_hdr),
                    "--work-width",
                    "16",
                    "--json",
                ])),
            ),
            ("process", c(v(&["process", &s(&run)]))),
            (
                "plan",
                c(v(&[
                    "plan",
                    &s(&run),
                    "--chunks",
                    "3",
                    "--out",
                    &s(&dir.join("plan")),
                ])),
            ),
            (
                "simulate",
                c(v(&[
                    "simulate",
                    "--scene",
                    &s(&self.scene),
                    "--stage",
                    &s(&self.stage),
                    "--conditions",
                    &s(&self.conditions),
                    "--out",
                    &out,
                ])),
            ),
            (
                "capture",
                c(v(&[
                    "capture",
                    "--scene",
                    &s(&self.scene),
                    "--stage",
                    "ls156",
                    "--conditions",
                    "4+6",
                    "--out",
                    &out,
                    "--frames",
                    "12",
                    "--no-exr",
                ])),
            ),
            (
                "relight",
                c(v(&[
                    "relight",
                    "--photos",
                    &s(&self.photos),
                    "--env",
                    &s(&self.em_exr),
                    "--out",
                    &s(&dir.join("o.exr")),
                    "--edit-file",
                    &s(&self.edits),
                ])),
            ),
            (
                "eval",
                c(v(&[
                    "eval",
                    "--scene",
                    &s(&self.scene),
                    "--stage",
                    "ls156",
                    "--env",
                    &s(&self.em_exr),
                    "--work-width",
                    "32",
                    "--budget",
                    "10",
                ])),
            ),
        ]
    }
}

/// One generated command, run in its own folder.
pub struct Case {
    pub args: Vec<String>,
    pub dir: PathBuf,
    /// What was mutated (for the failure message).
    pub what: String,
}

#[derive(Debug, Clone, PartialEq)]
pub enum End {
    Exit(i32),
    Signal(i32),
    TimedOut,
}

pub struct Outcome {
    pub end: End,
    pub stderr: String,
    pub args: Vec<String>,
    pub what: String,
}

impl Outcome {
    pub fn detail(&self) -> String {
        let tail: String = self
            .stderr
            .chars()
            .rev()
            .take(1200)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        format!(
            "{:?} after `relume {}` ({})\n{tail}",
            self.end,
            self.args.join(" "),
            self.what
        )
    }
    /// The contract: status 0, or status 2 with an error message on stderr.
    pub fn ok(&self) -> bool {
        match self.end {
            End::Exit(0) => true,
            End::Exit(2) => self.stderr.contains("rror"),
            _ => false,
        }
    }
}

impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.detail())
    }
}

/// Runs one case under the time limit and the address-space cap.
pub fn execute(c: &Case) -> Outcome {
    let mut cmd = Command::new("sh");
    cmd.arg("-c")
        .arg(format!("ulimit -v {ADDRESS_SPACE_KIB}; exec \"$0\" \"$@\""))
        .arg(bin())
        .args(&c.args)
        .current_dir(&c.dir)
        .env("RUST_BACKTRACE", "0")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().unwrap();
    let mut err = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut v = Vec::new();
        let _ = std::io::Read::read_to_end(&mut err, &mut v);
        v
    });
    let t0 = Instant::now();
    let end = loop {
        if let Some(st) = child.try_wait().unwrap() {
            use std::os::unix::process::ExitStatusExt;
            break match (st.code(), st.signal()) {
                (Some(c), _) => End::Exit(c),
                (None, Some(sig)) => End::Signal(sig),
                _ => End::Signal(-1),
            };
        }
        if t0.elapsed() > CASE_TIME_LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            break End::TimedOut;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let stderr = String::from_utf8_lossy(&reader.join().unwrap()).into_owned();
    Outcome {
        end,
        stderr,
        args: c.args.clone(),
        what: c.what.clone(),
    }
}

// ---------------------------------------------------------------------------------------------
// Value pools.

/// Numbers and not-numbers for numeric flags and keys.
const NUMS: &[&str] = &[
    "0",
    "1",
    "-1",
    "2",
    "3",
    "0.5",
    "-0",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-320",
    "18446744073709551616",
    "18446744073709551615",
    "9223372036854775807",
    "4294967297",
    "65536",
    "100000",
    "1e9",
    "abc",
    "",
    "1,2",
    "0x10",
    " 3",
    "-2147483649",
    "7.5e3",
];

/// TOML / JSON values of every type.
fn toml_value(r: &mut Rng) -> toml::Value {
    use toml::Value as V;
    match r.below(14) {
        0 => V::Integer(0),
        1 => V::Integer(-1),
        2 => V::Integer(i64::MAX),
        3 => V::Integer(i64::MIN),
        4 => V::Integer(1 << 31),
        5 => V::Float(f64::NAN),
        6 => V::Float(f64::INFINITY),
        7 => V::Float(-1e308),
        8 => V::Float(1e-320),
        9 => V::String(String::new()),
        10 => V::String("zzz".into()),
        11 => V::Boolean(true),
        12 => V::Array(vec![]),
        _ => V::Integer([2, 3, 100, 100_000, 10_000_000][r.below(5)]),
    }
}

fn json_value(r: &mut Rng) -> serde_json::Value {
    use serde_json::json;
    match r.below(13) {
        0 => json!(0),
        1 => json!(-1),
        2 => json!(u64::MAX),
        3 => json!(i64::MIN),
        4 => json!(1e308),
        5 => json!(-1e308),
        6 => json!(""),
        7 => json!("zzz"),
        8 => json!(null),
        9 => json!(true),
        10 => json!([]),
        11 => json!({}),
        _ => json!([2, 3, 100, 100_000, 1u64 << 40][r.below(5)]),
    }
}

/// Every leaf of a TOML tree, as a path of keys and array indices.
fn toml_leaves(v: &toml::Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                path.push(k.clone());
                out.push(path.clone());
                toml_leaves(x, path, out);
                path.pop();
            }
        }
        toml::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                path.push(format!("#{i}"));
                out.push(path.clone());
                toml_leaves(x, path, out);
                path.pop();
            }
        }
        _ => {}
    }
}

fn toml_at<'a>(v: &'a mut toml::Value, path: &[String]) -> Option<&'a mut toml::Value> {
    let mut cur = v;
    for k in path {
        cur = match (cur, k.strip_prefix('#')) {
            (toml::Value::Array(a), Some(i)) => a.get_mut(i.parse::<usize>().ok()?)?,
            (toml::Value::Table(t), None) => t.get_mut(k)?,
            _ => return None,
        };
    }
    Some(cur)
}

/// A mutated TOML text: one key set to another value or type, removed, an unknown key added, or
/// the text itself truncated or garbled. Returns the text and what was done.
pub fn mutate_toml(text: &str, r: &mut Rng) -> (String, String) {
    let mut v: toml::Value = match toml::from_str(text) {
        Ok(v) => v,
        Err(_) => return (text.to_owned(), "unparsable base".into()),
    };
    let mut leaves = Vec::new();
    toml_leaves(&v, &mut Vec::new(), &mut leaves);
    match r.below(10) {
        0 => {
            let cut = r.below(text.len() + 1);
            let cut = (0..=cut)
                .rev()
                .find(|&i| text.is_char_boundary(i))
                .unwrap_or(0);
            (text[..cut].to_owned(), format!("truncated at byte {cut}"))
        }
        1 => {
            let mut b = text.as_bytes().to_vec();
            let i = r.below(b.len());
            b[i] = *r.pick(&[b'[', b'"', b'=', b'\n', b'}', 0xff, b'#']);
            (
                String::from_utf8_lossy(&b).into_owned(),
                format!("byte {i} garbled"),
            )
        }
        2 if !leaves.is_empty() => {
            let p = r.pick(&leaves).clone();
            let (parent, last) = p.split_at(p.len() - 1);
            if let Some(toml::Value::Table(t)) = toml_at(&mut v, parent) {
                t.remove(&last[0]);
            }
            (
                toml::to_string(&v).unwrap_or_default(),
                format!("removed {}", p.join(".")),
            )
        }
        3 => {
            if let Some(t) = v.as_table_mut() {
                t.insert("unexpected_key".into(), toml::Value::Integer(1));
            }
            (
                toml::to_string(&v).unwrap_or_default(),
                "unknown key".into(),
            )
        }
        _ if !leaves.is_empty() => {
            let p = r.pick(&leaves).clone();
            let nv = toml_value(r);
            let what = format!("{} = {nv}", p.join("."));
            if let Some(slot) = toml_at(&mut v, &p) {
                *slot = nv;
            }
            (
                toml::to_string(&v).unwrap_or_else(|_| text.to_owned()),
                what,
            )
        }
        _ => (text.to_owned(), "unchanged".into()),
    }
}

fn json_leaves(v: &serde_json::Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        serde_json::Value::Object(o) => {
            for (k, x) in o {
                path.push(k.clone());
                out.push(path.clone());
                json_leaves(x, path, out);
                path.pop();
            }
        }
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                path.push(format!("#{i}"));
                out.push(path.clone());
                json_leaves(x, path, out);
                path.pop();
            }
        }
        _ => {}
    }
}

fn json_at<'a>(v: &'a mut serde_json::Value, path: &[String]) -> Option<&'a mut serde_json::Value> {
    let mut cur = v;
    for k in path {
        cur = match k.strip_prefix('#') {
            Some(i) => cur.get_mut(i.parse::<usize>().ok()?)?,
            None => cur.get_mut(k)?,
        };
    }
    Some(cur)
}

/// A mutated JSON text (the same kinds of change as [`mutate_toml`]).
pub fn mutate_json(text: &str, r: &mut Rng) -> (String, String) {
    let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
    let mut leaves = Vec::new();
    json_leaves(&v, &mut Vec::new(), &mut leaves);
    match r.below(8) {
        0 => {
            let cut = r.below(text.len() + 1);
            (text[..cut].to_owned(), format!("truncated at byte {cut}"))
        }
        1 if !leaves.is_empty() => {
            let p = r.pick(&leaves).clone();
            let (parent, last) = p.split_at(p.len() - 1);
            if let Some(x) = json_at(&mut v, parent) {
                if let Some(o) = x.as_object_mut() {
                    o.remove(&last[0]);
                } else if let (Some(a), Some(i)) = (x.as_array_mut(), last[0].strip_prefix('#')) {
                    let i: usize = i.parse().unwrap();
                    if i < a.len() {
                        a.remove(i);
                    }
                }
            }
            (v.to_string(), format!("removed {}", p.join(".")))
        }
        _ if !leaves.is_empty() => {
            let p = r.pick(&leaves).clone();
            let nv = json_value(r);
            let what = format!("{} = {nv}", p.join("."));
            if let Some(slot) = json_at(&mut v, &p) {
                *slot = nv;
            }
            (v.to_string(), what)
        }
        _ => (text.to_owned(), "unchanged".into()),
    }
}

/// A damaged binary file: truncated, bytes overwritten, zeroed, or replaced by garbage.
pub fn mutate_bytes(b: &[u8], r: &mut Rng) -> (Vec<u8>, String) {
    let mut v = b.to_vec();
    match r.below(5) {
        0 => {
            let cut = r.below(v.len());
            v.truncate(cut);
            (v, format!("truncated to {cut} bytes"))
        }
        1 => {
            let n = 1 + r.below(8);
            let at = r.below(v.len());
            for k in 0..n {
                if let Some(x) = v.get_mut(at + k) {
                    *x = r.next() as u8;
                }
            }
            (v, format!("{n} bytes at {at} overwritten"))
        }
        2 => {
            // The header region, where the sizes and offsets live.
            let at = r.below(v.len().min(400));
            let val = *r.pick(&[0u8, 0xff, 0x7f, 0x80]);
            for x in v.iter_mut().skip(at).take(4) {
                *x = val;
            }
            (v, format!("header bytes {at}..{} set to {val:#x}", at + 4))
        }
        3 => (Vec::new(), "empty".into()),
        _ => (
            (0..200 + r.below(4000)).map(|_| r.next() as u8).collect(),
            "random bytes".into(),
        ),
    }
}

// ---------------------------------------------------------------------------------------------
// The generator.

/// The flags of each base command that take a value, with the pool their mutations draw from.
fn flag_pool(family: &str) -> &'static [&'static str] {
    match family {
        "fit" | "fit-hdr" => &[
            "--sh-order",
            "--local-lights",
            "--width-deg",
            "--w-max",
            "--max-iter",
            "--work-width",
            "--solver",
            "--objective",
            "--non-finite",
            "--env",
            "--lights",
        ],
        "process" => &[
            "--sink",
            "--mode",
            "--lambda",
            "--temporal",
            "--edit",
            "--control",
            "--plan",
            "--chunk",
        ],
        "plan" => &["--chunks", "--warmup", "--out", "--verify"],
        "simulate" => &[
            "--time",
            "--scene",
            "--stage",
            "--conditions",
            "--env",
            "--out",
        ],
        "capture" => &[
            "--frames",
            "--fps",
            "--tracking-period",
            "--drop",
            "--scene",
            "--stage",
            "--conditions",
        ],
        "relight" => &[
            "--w-max",
            "--work-width",
            "--exposure",
            "--objective",
            "--edit",
            "--png",
            "--photos",
            "--env",
        ],
        "eval" => &[
            "--budget",
            "--sh-order",
            "--width-deg",
            "--work-width",
            "--objective",
            "--env",
            "--scene",
            "--stage",
        ],
        _ => &[],
    }
}

/// Values for a flag: numbers for numeric flags, and for the others strings that are paths,
/// names, edit specs or sink specs, mostly wrong.
fn flag_value(flag: &str, fx: &Fixture, r: &mut Rng) -> String {
    let text: &[&str] = match flag {
        "--sink" => &[
            "exr:",
            "png:",
            "y4m:",
            "y4m420:-",
            "nope:x",
            "exr-piz:out2",
            "v4l2:/dev/null",
            ":",
            "exr:/proc/x",
        ],
        "--edit" => &[
            "light=L3:scale=0.5",
            "light=L99:scale=1",
            "light=L1:widen=2",
            "light=L1:exponent=1e300",
            "sh:scale=nan",
            "light=dir:0,0,0:scale=1",
            "light=:",
            "",
            "light=L1:scale=1:scale=2",
            "light=#99999999999:remove",
        ],
        "--control" => &["abc", "999999", "1.2.3.4.5:0", ":", "[::1]:x"],
        "--mode" => &["live", "offline", "fast", ""],
        "--temporal" => &["none", "causal", "smooth", "smoother", "x"],
        "--solver" => &["exact", "nelder-mead", "nm", ""],
        "--objective" => &["em", "diffuse", "glossy", "gloss", ""],
        "--non-finite" => &["reject", "zero", "clamp"],
        "--scene" => &[
            "head",
            "sphere",
            "nope",
            "/nonexistent.toml",
            "/dev/null",
            "/",
        ],
        "--stage" => &["ls156", "ls253", "ls0", "/dev/null", "/"],
        "--conditions" => &[
            "9+11",
            "4+6",
            "olat",
            "uniform",
            "0+0",
            "400+400",
            "sh9",
            "/dev/null",
        ],
        "--drop" => &["0", "1,1,1", "18446744073709551615", "-1", "x", "0,5,39"],
        "--env" | "--lights" | "--photos" | "--verify" => &["/nonexistent", "/dev/null", "/", ""],
        // a plan folder is written into (chunk-i.json): never one outside the case's folder
        "--plan" => &["/nonexistent", "/dev/null", "", "."],
        // Output paths stay inside the case's folder (the harness runs as root in CI): a missing
        // parent, the empty path, a relative file, the case folder itself and an existing file.
        "--png" | "--out" => &["/nonexistent/dir/x.png", "", "out.png", ".", "run.toml"],
        _ => &[],
    };
    // (The draw happens only when there is a text value, as before: the same seed, the same cases.)
    if !(text.is_empty() || matches!(flag, "--env") && r.chance(0.2)) {
        return r.pick(text).to_string();
    }
    if flag == "--env" {
        return s(&fx.em_hdr);
    }
    r.pick(NUMS).to_string()
}

/// Sets `flag` to `val` in `args` (replacing its value, or appending both).
fn set_flag(args: &mut Vec<String>, flag: &str, val: String) {
    if let Some(i) = args.iter().position(|a| a == flag) {
        if i + 1 < args.len() && !args[i + 1].starts_with("--") {
            args[i + 1] = val;
            return;
        }
    }
    args.push(flag.to_owned());
    args.push(val);
}

/// The input files a case may damage, by family.
#[derive(Clone, Copy, Debug)]
enum Target {
    Flag,
    RunFile,
    Scene,
    Stage,
    Conditions,
    Lights,
    EditFile,
    RunEdits,
    Index,
    PhotoExr,
    EmExr,
    EmHdr,
    Manifest,
    FrameFile,
    FastFile,
    MissingFrames,
}

/// Copies the directory tree `from` to `to` (created).
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

fn files_with(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = walk(dir)
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .collect();
    v.sort();
    v
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// Case `i` of the run seeded with `seed`: one base command and one mutation.
pub fn generate(fx: &Fixture, seed: u64, i: usize) -> Case {
    let mut r = Rng::new(seed ^ (i as u64).wrapping_mul(0xA24B_AED4_963E_E407));
    let dir = fx.root.join(format!("case{i}"));
    let bases = fx.bases(&dir);
    let targets: &[(Target, &str)] = &[
        (Target::Flag, ""),
        (Target::Flag, ""),
        (Target::Flag, ""),
        (Target::RunFile, "process"),
        (Target::RunFile, "plan"),
        (Target::RunEdits, "process"),
        (Target::Scene, "simulate"),
        (Target::Scene, "eval"),
        (Target::Stage, "simulate"),
        (Target::Conditions, "simulate"),
        (Target::Lights, "fit"),
        (Target::EditFile, "relight"),
        (Target::Index, "relight"),
        (Target::Index, "relight"),
        (Target::PhotoExr, "relight"),
        (Target::EmExr, "fit"),
        (Target::EmHdr, "fit-hdr"),
        (Target::Manifest, "process"),
        (Target::Manifest, "plan"),
        (Target::FrameFile, "process"),
        (Target::FastFile, "process"),
        (Target::MissingFrames, "process"),
    ];
    let (target, fam) = *r.pick(targets);
    let fam = if fam.is_empty() {
        bases[r.below(bases.len())].0
    } else {
        fam
    };
    let mut case = bases.into_iter().find(|b| b.0 == fam).unwrap().1;
    let run = dir.join("run.toml");
    let what = match target {
        Target::Flag => {
            let flags = flag_pool(fam);
            match r.below(10) {
                0 => {
                    case.args.push(format!("--no-such-flag{}", r.below(3)));
                    "unknown flag".into()
                }
                1 => {
                    // a flag named twice
                    let f = r.pick(flags).to_string();
                    let v = flag_value(&f, fx, &mut r);
                    case.args.extend([f.clone(), v.clone(), f.clone(), v]);
                    format!("{f} twice")
                }
                _ => {
                    let n = 1 + r.below(2);
                    let mut w = Vec::new();
                    for _ in 0..n {
                        let f = r.pick(flags).to_string();
                        let v = flag_value(&f, fx, &mut r);
                        w.push(format!("{f} {v:?}"));
                        set_flag(&mut case.args, &f, v);
                    }
                    w.join(", ")
                }
            }
        }
        Target::RunFile => {
            let (t, w) = mutate_toml(&fx.run_text, &mut r);
            std::fs::write(&run, t).unwrap();
            format!("run file: {w}")
        }
        Target::RunEdits => {
            let (t, w) = mutate_toml(&std::fs::read_to_string(&fx.edits).unwrap(), &mut r);
            let e = dir.join("e.toml");
            std::fs::write(&e, t).unwrap();
            let text = fx.run_text.replace(
                "[source]",
                &format!("edit_file = \"{}\"\n\n[source]", s(&e)),
            );
            std::fs::write(&run, text).unwrap();
            format!("run's edit file: {w}")
        }
        Target::Scene | Target::Stage | Target::Conditions | Target::Lights | Target::EditFile => {
            let (src, flag) = match target {
                Target::Scene => (&fx.scene, "--scene"),
                Target::Stage => (&fx.stage, "--stage"),
                Target::Conditions => (&fx.conditions, "--conditions"),
                Target::Lights => (&fx.lights, "--lights"),
                _ => (&fx.edits, "--edit-file"),
            };
            let (t, w) = mutate_toml(&std::fs::read_to_string(src).unwrap(), &mut r);
            let p = dir.join("mutated.toml");
            std::fs::write(&p, t).unwrap();
            set_flag(&mut case.args, flag, s(&p));
            format!("{flag} file: {w}")
        }
        Target::Index | Target::PhotoExr => {
            let photos = dir.join("photos");
            copy_dir(&fx.photos, &photos);
            set_flag(&mut case.args, "--photos", s(&photos));
            if matches!(target, Target::Index) {
                let p = photos.join("index.json");
                let (t, w) = mutate_json(&std::fs::read_to_string(&p).unwrap(), &mut r);
                std::fs::write(&p, t).unwrap();
                format!("index.json: {w}")
            } else {
                let exrs = files_with(&photos, "exr");
                let p = r.pick(&exrs).clone();
                let (b, w) = mutate_bytes(&std::fs::read(&p).unwrap(), &mut r);
                std::fs::write(&p, b).unwrap();
                format!("photo {}: {w}", p.file_name().unwrap().to_string_lossy())
            }
        }
        Target::EmExr | Target::EmHdr => {
            let src = if matches!(target, Target::EmExr) {
                &fx.em_exr
            } else {
                &fx.em_hdr
            };
            let (b, w) = mutate_bytes(&std::fs::read(src).unwrap(), &mut r);
            let p = dir.join(src.file_name().unwrap());
            std::fs::write(&p, b).unwrap();
            set_flag(&mut case.args, "--env", s(&p));
            format!("EM {}: {w}", p.file_name().unwrap().to_string_lossy())
        }
        Target::Manifest | Target::FrameFile | Target::FastFile | Target::MissingFrames => {
            let rec = dir.join("rec");
            copy_dir(&fx.rec, &rec);
            std::fs::write(&run, fx.run_text.replace(&s(&fx.rec), &s(&rec))).unwrap();
            match target {
                Target::Manifest => {
                    let p = rec.join("manifest.json");
                    let (t, w) = mutate_json(&std::fs::read_to_string(&p).unwrap(), &mut r);
                    std::fs::write(&p, t).unwrap();
                    format!("manifest: {w}")
                }
                Target::FrameFile => {
                    let exrs = files_with(&rec, "exr");
                    let p = r.pick(&exrs).clone();
                    let (b, w) = mutate_bytes(&std::fs::read(&p).unwrap(), &mut r);
                    std::fs::write(&p, b).unwrap();
                    // read the EXR frames, not the fast form
                    let fast: Vec<PathBuf> = walk(&rec)
                        .into_iter()
                        .filter(|p| !p.extension().is_some_and(|e| e == "exr" || e == "json"))
                        .collect();
                    for f in fast {
                        let _ = std::fs::remove_file(f);
                    }
                    format!(
                        "frame {}: {w} (fast form removed)",
                        p.file_name().unwrap().to_string_lossy()
                    )
                }
                Target::FastFile => {
                    let fast: Vec<PathBuf> = walk(&rec)
                        .into_iter()
                        .filter(|p| !p.extension().is_some_and(|e| e == "exr" || e == "json"))
                        .collect();
                    if fast.is_empty() {
                        return Case {
                            what: "no fast file".into(),
                            ..case
                        };
                    }
                    let p = r.pick(&fast).clone();
                    let (b, w) = mutate_bytes(&std::fs::read(&p).unwrap(), &mut r);
                    std::fs::write(&p, b).unwrap();
                    format!(
                        "fast file {}: {w}",
                        p.file_name().unwrap().to_string_lossy()
                    )
                }
                _ => {
                    let exrs = files_with(&rec, "exr");
                    let n = 1 + r.below(exrs.len());
                    let mut gone = Vec::new();
                    for _ in 0..n {
                        let p = r.pick(&exrs);
                        if std::fs::remove_file(p).is_ok() {
                            gone.push(p.file_name().unwrap().to_string_lossy().into_owned());
                        }
                    }
                    if r.chance(0.5) {
                        for f in walk(&rec)
                            .into_iter()
                            .filter(|p| !p.extension().is_some_and(|e| e == "exr" || e == "json"))
                        {
                            let _ = std::fs::remove_file(f);
                        }
                        gone.push("the fast form".into());
                    }
                    format!("missing frames: {}", gone.join(", "))
                }
            }
        }
    };
    case.what = format!("case {i}, {fam}: {what}");
    case
}

/// How the cases ended, by family and end.
pub struct Report {
    pub total: usize,
    pub by_end: BTreeMap<String, usize>,
    pub failures: Vec<Outcome>,
}

impl Report {
    pub fn table(&self) -> String {
        let rows: Vec<String> = self
            .by_end
            .iter()
            .map(|(k, v)| format!("  {k:<28} {v:>6}"))
            .collect();
        format!("harness: {} cases\n{}", self.total, rows.join("\n"))
    }
}

/// Runs cases `0..n` on two threads; each case's folder is removed when it has run.
pub fn run_cases(fx: &Fixture, seed: u64, n: usize) -> Report {
    let next = AtomicUsize::new(0);
    let report = Mutex::new(Report {
        total: 0,
        by_end: BTreeMap::new(),
        failures: Vec::new(),
    });
    std::thread::scope(|sc| {
        for _ in 0..2 {
            sc.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= n {
                    break;
                }
                let case = generate(fx, seed, i);
                let out = execute(&case);
                let fam = case.args[0].clone();
                let _ = std::fs::remove_dir_all(&case.dir);
                let mut rep = report.lock().unwrap();
                rep.total += 1;
                let key = format!("{fam} {:?}", out.end);
                *rep.by_end.entry(key).or_default() += 1;
                if !out.ok() {
                    rep.failures.push(out);
                }
            });
        }
    });
    report.into_inner().unwrap()
}
