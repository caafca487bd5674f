//! Every run file in `configs/runs/` runs through the binary, after the capture commands
//! its README gives, and writes frames — exactly as a new user following `configs/runs/README.md`
//! would. The capture commands are read from the README itself (its `sh` block), so the README and
//! this test cannot drift apart.

use std::path::PathBuf;
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The `relume …` lines of the README's first `sh` block.
fn readme_commands() -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(repo().join("configs/runs/README.md")).unwrap();
    let block = text
        .split("```sh")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .expect("configs/runs/README.md has an ```sh block");
    block
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("relume "))
        .map(|l| l.split_whitespace().skip(1).map(String::from).collect())
        .collect()
}

fn y4m_frames(bytes: &[u8]) -> usize {
    bytes
        .windows(6)
        .filter(|w| w == b"FRAME\n" || w == b"FRAME ")
        .count()
}

#[test]
fn every_run_file_writes_frames_after_the_readme_captures() {
    let cmds = readme_commands();
    assert!(
        cmds.len() >= 2,
        "README gives the capture commands: {cmds:?}"
    );
    // As on a fresh clone: the capture directories do not exist yet (capture refuses to overwrite).
    for args in &cmds {
        if let Some(i) = args.iter().position(|a| a == "--out") {
            let _ = std::fs::remove_dir_all(repo().join(&args[i + 1]));
        }
    }
    // The captures are independent: run them side by side (each renders mostly on one core).
    let children: Vec<_> = cmds
        .iter()
        .map(|args| {
            Command::new(env!("CARGO_BIN_EXE_relume"))
                .args(args)
                .current_dir(repo())
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for (c, args) in children.into_iter().zip(&cmds) {
        let o = c.wait_with_output().unwrap();
        assert!(
            o.status.success(),
            "relume {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(repo().join("configs/runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    let mut ran = 0;
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        if text.contains("device = ") {
            // A camera run (live-camera.toml) needs a camera: `process::run_file_errors` checks it
            // parses, and tools/v4l2-guest (CI) streams a run file of the same form (a `device`
            // source, tracking lock, live mode, loopback sink) through real v4l2loopback devices,
            // at 64×64 with block demux, which the emulated CPU can relight.
            continue;
        }
        if text.contains("genicam = ") {
            // A GenICam run (genicam-live.toml) needs a camera: `process::run_file_errors` checks
            // it parses, and `process::genicam_live` (CI, `needs aravis`) runs run files of the
            // same form (a `genicam` source with `[source.features]`, tracking lock) against
            // `relume-fake-gige` over real GigE Vision.
            continue;
        }
        let to_stdout = text.contains("sink = \"y4m:-\"");
        let mut c = Command::new(env!("CARGO_BIN_EXE_relume"));
        c.arg("process").arg(f).current_dir(repo());
        if !to_stdout {
            c.arg("--json");
        }
        let o = c.output().unwrap();
        let name = f.file_name().unwrap().to_string_lossy();
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let written = if to_stdout {
            y4m_frames(&o.stdout) as u64
        } else {
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            // A run file with `resume = true` skips the frames an earlier run of it wrote: those
            // are written too.
            v["output_frames"].as_u64().unwrap() + v["step_skips"]["resumed"].as_u64().unwrap()
        };
        assert!(written > 0, "{name}: no frame written");
        ran += 1;
    }
    assert!(ran >= 4, "{ran} run files ran");
}
