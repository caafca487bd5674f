//! `relume stage-program` writes a program a sequencer can read (`docs/stage-program.md`), on the
//! runtime's schedule, and `relume capture --program` records exactly that program: the same
//! conditions, rate, tracking period and sequence, frame by frame. A flag that disagrees with the
//! program and a corrupted program are refused, naming the file.

use relume::stage::program::StageProgram;
use relume_pipeline::recording::schedule_label;
use relume_pipeline::Label;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn relume(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn must(o: Output, what: &str) -> Output {
    assert!(
        o.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// The failure's stderr; the run must have exited 2 (a usage or input error), not crashed.
fn refused(o: Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{what}: {err}");
    err
}

/// `relume stage-program --stage ls253 --conditions 9+11 --tracking-period 21 --fps 1000` into
/// `dir/program`.
fn write_program(dir: &Path) -> PathBuf {
    let out = dir.join("program");
    must(
        relume(&[
            "stage-program",
            "--stage",
            "ls253",
            "--conditions",
            "9+11",
            "--tracking-period",
            "21",
            "--fps",
            "1000",
            "--out",
            s(&out),
        ]),
        "stage-program",
    );
    out
}

/// A 16×16 capture of the head of `frames` frames from `program`, with `extra` flags.
fn capture(program: &Path, out: &Path, frames: u64, extra: &[&str]) -> Output {
    let frames = frames.to_string();
    let mut args = vec![
        "capture",
        "--program",
        s(program),
        "--scene",
        "head",
        "--size",
        "16x16",
        "--no-exr",
        "--frames",
        &frames,
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    relume(&args)
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn the_program_files_parse_and_the_sequence_is_the_runtimes_schedule() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_program(tmp.path());
    let p = json(&dir.join("program.json"));
    assert_eq!(p["format"], "relume-stage-program");
    assert_eq!(p["version"], 1);
    assert_eq!(p["stage"]["name"], "ls253");
    assert_eq!(p["stage"]["leds"], 253);
    assert_eq!(p["condition_set"]["name"], "9+11");
    assert_eq!(p["fps"], 1000.0);
    assert_eq!(p["tracking_period"], 21);
    assert_eq!(p["timing"]["frame_period_us"], 1000.0);
    assert_eq!(p["timing"]["latch"], "before_exposure");
    let conditions: Vec<&str> = p["conditions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(conditions.len(), 20);
    let sequence = p["sequence"].as_array().unwrap();
    assert_eq!(sequence.len(), 21);
    let seq_csv = std::fs::read_to_string(dir.join("sequence.csv")).unwrap();
    let mut seq_lines = seq_csv.lines();
    assert_eq!(seq_lines.next(), Some("slot,condition,start_us"));
    for (k, slot) in sequence.iter().enumerate() {
        let want = match schedule_label(k as u64, conditions.len(), Some(21)) {
            Label::Condition(c) => conditions[c as usize],
            _ => "tracking",
        };
        assert_eq!(slot["slot"], k);
        assert_eq!(slot["condition"], want, "slot {k}");
        let line = seq_lines.next().unwrap();
        assert_eq!(
            line,
            format!("{k},{want},{}", k * 1000),
            "sequence.csv slot {k}"
        );
    }
    assert_eq!(seq_lines.next(), None);

    let drive = std::fs::read_to_string(dir.join("drive.csv")).unwrap();
    let mut lines = drive.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[..5], ["led", "x", "y", "z", "solid_angle"]);
    assert_eq!(header[5..25], conditions[..]);
    assert_eq!(header[25], "tracking");
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 253);
    for (j, row) in rows.iter().enumerate() {
        let v: Vec<f64> = row.split(',').map(|c| c.parse().unwrap()).collect();
        assert_eq!(v.len(), 26, "row {j}");
        assert_eq!(v[0], j as f64);
        let len = (v[1] * v[1] + v[2] * v[2] + v[3] * v[3]).sqrt();
        assert!((len - 1.0).abs() < 1e-12, "row {j}: direction length {len}");
        assert!(v[4] > 0.0, "row {j}: solid angle {}", v[4]);
        assert!(v[5..].iter().all(|d| (0.0..=1.0).contains(d)), "row {j}");
        assert_eq!(v[25], 1.0);
    }
    // The library reads what the binary wrote.
    let loaded = StageProgram::load(&dir).unwrap();
    assert_eq!(loaded.stage().len(), 253);
}

#[test]
fn a_capture_from_the_program_shows_its_sequence_frame_by_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_program(tmp.path());
    let rec = tmp.path().join("rec");
    // Two periods and a bit; --fps and --tracking-period as the program has them are accepted.
    must(
        capture(
            &dir,
            &rec,
            45,
            &["--fps", "1000", "--tracking-period", "21"],
        ),
        "capture --program",
    );
    let program = json(&dir.join("program.json"));
    let m = json(&rec.join("manifest.json"));
    let names: Vec<&serde_json::Value> = program["conditions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| &c["name"])
        .collect();
    let recorded: Vec<&serde_json::Value> = m["conditions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| &c["name"])
        .collect();
    assert_eq!(recorded, names);
    assert_eq!(m["fps"], program["fps"]);
    assert_eq!(m["tracking_period"], program["tracking_period"]);
    let sequence = program["sequence"].as_array().unwrap();
    let frames = m["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 45);
    for (k, f) in frames.iter().enumerate() {
        let slot = &sequence[k % sequence.len()]["condition"];
        let shown = match &f["condition"] {
            serde_json::Value::Number(c) => names[c.as_u64().unwrap() as usize].clone(),
            other => other.clone(),
        };
        assert_eq!(&shown, slot, "frame {k}");
        assert_eq!(f["timestamp"], k as f64 / 1000.0, "frame {k}");
    }
}

#[test]
fn capture_refuses_a_flag_that_disagrees_with_the_program() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_program(tmp.path());
    for (flags, named) in [
        (&["--fps", "240"][..], "--fps 240"),
        (&["--tracking-period", "41"][..], "--tracking-period 41"),
        (&["--conditions", "4+6"][..], "--conditions 4+6"),
        (&["--stage", "ls156"][..], "--stage ls156"),
    ] {
        let rec = tmp.path().join("rec");
        let err = refused(capture(&dir, &rec, 3, flags), named);
        assert!(
            err.contains(named) && err.contains("program.json") && err.contains("disagrees"),
            "{named}: {err}"
        );
        assert!(!rec.join("manifest.json").exists(), "{named}: recorded");
    }
}

/// A fresh copy of a written program with `file` edited by `edit`.
fn corrupted(tmp: &Path, file: &str, edit: impl FnOnce(String) -> String) -> PathBuf {
    let dir = write_program(tmp);
    let path = dir.join(file);
    let text = std::fs::read_to_string(&path).unwrap();
    let edited = edit(text.clone());
    assert_ne!(edited, text, "the edit of {file} changed nothing");
    std::fs::write(&path, edited).unwrap();
    dir
}

#[test]
fn a_corrupted_program_is_refused_naming_the_file() {
    let cases: [(&str, fn(String) -> String, &[&str]); 5] = [
        (
            "drive.csv",
            |t| {
                let mut lines: Vec<String> = t.lines().map(String::from).collect();
                let mut cells: Vec<&str> = lines[8].split(',').collect();
                cells[6] = "1.25";
                lines[8] = cells.join(",");
                lines.join("\n") + "\n"
            },
            &["drive.csv", "row 7 column sh_01", "1.25", "[0, 1]"],
        ),
        (
            "drive.csv",
            |t| {
                let mut lines: Vec<&str> = t.lines().collect();
                lines.truncate(200);
                lines.join("\n") + "\n"
            },
            &["drive.csv", "rows", "199", "253"],
        ),
        (
            "program.json",
            |t| t.replacen("\"fps\"", "\"gain\": 2,\n  \"fps\"", 1),
            &["program.json", "unknown key `gain`"],
        ),
        (
            "program.json",
            |t| t.replacen("\"version\": 1", "\"version\": 7", 1),
            &["program.json", "`version` is 7"],
        ),
        (
            "sequence.csv",
            |t| t.replacen("\n3,sh_02,3000\n", "\n3,sh_02,3500\n", 1),
            &["sequence.csv", "line 5", "3500"],
        ),
    ];
    for (i, (file, edit, names)) in cases.into_iter().enumerate() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = corrupted(tmp.path(), file, edit);
        let rec = tmp.path().join("rec");
        let err = refused(capture(&dir, &rec, 3, &[]), &format!("case {i} ({file})"));
        for n in names {
            assert!(err.contains(n), "case {i}: `{n}` not in: {err}");
        }
        assert!(!rec.join("manifest.json").exists(), "case {i}: recorded");
    }
}

#[test]
fn a_program_whose_sequence_is_not_the_schedule_is_refused() {
    // Slots 1 and 2 swapped, in both files: a consistent program, but not the order the
    // recording format and the demuxer read.
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_program(tmp.path());
    let edit = |file: &str, pairs: [(&str, &str); 2]| {
        let path = dir.join(file);
        let mut text = std::fs::read_to_string(&path).unwrap();
        for (from, to) in pairs {
            assert!(text.contains(from), "{file}: {from}");
            text = text.replacen(from, to, 1);
        }
        std::fs::write(&path, text).unwrap();
    };
    edit(
        "program.json",
        [
            (
                "\"slot\": 1,\n      \"condition\": \"sh_00\"",
                "\"slot\": 1,\n      \"condition\": \"sh_01\"",
            ),
            (
                "\"slot\": 2,\n      \"condition\": \"sh_01\"",
                "\"slot\": 2,\n      \"condition\": \"sh_00\"",
            ),
        ],
    );
    edit(
        "sequence.csv",
        [
            ("\n1,sh_00,1000\n", "\n1,sh_01,1000\n"),
            ("\n2,sh_01,2000\n", "\n2,sh_00,2000\n"),
        ],
    );
    StageProgram::load(&dir).expect("the edited program is consistent");
    let err = refused(
        capture(&dir, &tmp.path().join("rec"), 3, &[]),
        "swapped sequence",
    );
    assert!(
        err.contains("program.json") && err.contains("slot 1") && err.contains("schedule"),
        "{err}"
    );
}
