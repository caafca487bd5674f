//! Every command in the README runs as written: the ```sh blocks are extracted and run in order,
//! `relume …` through the built binary, from a scratch copy of the repository's `configs/` (so
//! the run files' `../../target/…` paths land in the scratch directory, not in this checkout's
//! `target/`, which other tests use) with `tests/` linked beside it. A block marked
//! ```sh needs=<tool> needs an outside tool or a long time and is not run here; `cargo …` lines
//! are the build's own commands and are checked against the known ones, not run (`cargo run
//! --release -- demo` is run as `relume demo`).

use crate::harness_util::copy_dir;
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_relume");

/// Tools a ```sh needs=… block may name.
const KNOWN_NEEDS: &[&str] = &[
    "ffplay", "ffmpeg", "v4l2", "aravis", "slurm", "browser", "long",
];

/// The cargo commands the README may give.
const CARGO_COMMANDS: &[&str] = &[
    "cargo run --release -- demo",
    "cargo test --workspace --release",
    "cargo build --release",
    "cargo build --release --features v4l2",
    "cargo build --release --features genicam",
    "cargo install --path .",
];

/// A fenced block: its info string and its lines with their line numbers in the README.
struct Block {
    info: String,
    lines: Vec<(usize, String)>,
}

fn blocks(readme: &str) -> Vec<Block> {
    let mut out = Vec::new();
    let mut cur: Option<Block> = None;
    for (i, line) in readme.lines().enumerate() {
        if let Some(rest) = line.trim_start().strip_prefix("```") {
            match cur.take() {
                Some(b) => out.push(b),
                None => {
                    cur = Some(Block {
                        info: rest.trim().to_string(),
                        lines: Vec::new(),
                    })
                }
            }
        } else if let Some(b) = cur.as_mut() {
            b.lines.push((i + 1, line.to_string()));
        }
    }
    assert!(cur.is_none(), "README.md: a fenced block is not closed");
    out
}

/// A command line split into words as a POSIX shell would for the plain words and the single- or
/// double-quoted words the README uses (no expansions).
fn words(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut w = String::new();
    let mut quote: Option<char> = None;
    let mut any = false;
    for c in line.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => w.push(c),
            (None, '\'' | '"') => {
                quote = Some(c);
                any = true;
            }
            (None, c) if c.is_whitespace() => {
                if any || !w.is_empty() {
                    out.push(std::mem::take(&mut w));
                    any = false;
                }
            }
            (None, c) => w.push(c),
        }
    }
    assert!(quote.is_none(), "unclosed quote in `{line}`");
    if any || !w.is_empty() {
        out.push(w);
    }
    out
}

/// Runs `relume ARGS` in `dir`; panics with the README line and the error when it fails.
fn run(dir: &Path, n: usize, line: &str, args: &[String]) {
    let o = Command::new(BIN)
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "README.md:{n}: `{line}` exited {:?}:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn every_readme_command_runs_as_written() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let all = blocks(&readme);
    // The first block gives the two commands for a fresh machine: the main job, then the tests.
    let first = all
        .iter()
        .find(|b| b.info.starts_with("sh"))
        .expect("README.md has a ```sh block");
    let first: Vec<&str> = first
        .lines
        .iter()
        .map(|(_, l)| l.trim())
        .filter(|l| !l.is_empty())
        .collect();
    assert_eq!(
        first,
        [
            "cargo run --release -- demo",
            "cargo test --workspace --release"
        ],
        "README.md: the first commands are the main job and the tests"
    );
    let tmp = tempfile::tempdir().unwrap();
    copy_dir(&root.join("configs"), &tmp.path().join("configs"));
    std::os::unix::fs::symlink(root.join("tests"), tmp.path().join("tests")).unwrap();
    let mut ran = 0;
    for b in all
        .iter()
        .filter(|b| b.info.split_whitespace().next() == Some("sh"))
    {
        let needs: Vec<&str> = b
            .info
            .split_whitespace()
            .filter_map(|w| w.strip_prefix("needs="))
            .collect();
        for n in &needs {
            assert!(
                KNOWN_NEEDS.contains(n),
                "README.md: unknown needs={n} (known: {KNOWN_NEEDS:?})"
            );
        }
        if !needs.is_empty() {
            continue;
        }
        for (n, raw) in &b.lines {
            let line = raw.split(" #").next().unwrap().trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let w = words(line);
            match w[0].as_str() {
                "cargo" => {
                    assert!(
                        CARGO_COMMANDS.contains(&line),
                        "README.md:{n}: `{line}` is not one of the build's commands {CARGO_COMMANDS:?}"
                    );
                    if line == "cargo run --release -- demo" {
                        let out = tmp.path().join("demo_out").display().to_string();
                        run(tmp.path(), *n, line, &["demo".into(), "--out".into(), out]);
                        ran += 1;
                    }
                }
                "relume" => {
                    run(tmp.path(), *n, line, &w[1..]);
                    ran += 1;
                }
                other => panic!(
                    "README.md:{n}: a plain ```sh block runs `{other}`; mark the block ```sh needs=<tool>"
                ),
            }
        }
    }
    // A floor from the README's own uses (fit, simulate, eval, relight, capture, process, plan,
    // report, demo): a parser that stopped finding blocks would run none and pass.
    assert!(ran >= 15, "only {ran} README commands ran");
}

#[test]
fn words_split_like_a_shell() {
    assert_eq!(
        words("relume fit --env a.exr"),
        ["relume", "fit", "--env", "a.exr"]
    );
    assert_eq!(words("a 'b c' \"d\" ''"), ["a", "b c", "d", ""]);
}
