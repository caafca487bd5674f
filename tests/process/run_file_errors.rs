//! The run file is typed. Every key of a closed choice gets a wrong value, and the error
//! names the file, the key, the value and every allowed value, before any work starts (the
//! recording named here does not exist: the error must come from the run file, not the run).
//! Every numeric key out of range names the key, the value and the range.

use relume::process::RunFile;
use std::path::Path;

const BASE: &str =
    "[source]\nrecording = \"nowhere\"\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n";

fn err(table: &str, key: &str, value: &str) -> String {
    let text = if table == "source" {
        BASE.replace("[source]\n", &format!("[source]\n{key} = {value}\n"))
    } else {
        format!("{BASE}[{table}]\n{key} = {value}\n")
    };
    let e = RunFile::parse(&text, Path::new("dir/typo.toml"))
        .map(|_| ())
        .expect_err(&format!("{table}.{key} = {value} must be refused"));
    format!("{e}")
}

#[test]
fn every_closed_choice_names_key_value_and_choices() {
    let cases: &[(&str, &str, &[&str])] = &[
        ("demux", "mode", &["block", "sliding"]),
        ("demux", "policy", &["skip", "reuse"]),
        ("demux", "phase", &["labels", "tracking", "signature"]),
        ("demux", "gaps", &["index-and-time", "index"]),
        ("fit", "objective", &["em", "diffuse", "glossy"]),
        ("fit", "temporal", &["none", "causal", "smoother"]),
        ("fit", "method", &["joint", "paper"]),
        ("output", "mode", &["offline", "live"]),
        ("output", "tone_map", &["clamp", "reinhard"]),
        ("output", "sink", &["exr:", "png:", "y4m:", "v4l2:"]),
        ("env", "non_finite", &["reject", "zero"]),
        ("source", "form", &["auto", "fast", "exr"]),
        ("source", "pixel_format", &["yuyv"]),
    ];
    for (table, key, allowed) in cases {
        let bad = "\"reinhardt\"";
        let m = err(table, key, bad);
        assert!(m.contains("dir/typo.toml"), "{table}.{key}: no file: {m}");
        assert!(
            m.contains(&format!("{table}.{key}")),
            "{table}.{key}: no key: {m}"
        );
        assert!(m.contains("reinhardt"), "{table}.{key}: no value: {m}");
        for a in *allowed {
            assert!(m.contains(a), "{table}.{key}: does not offer `{a}`: {m}");
        }
        assert!(m.contains("line"), "{table}.{key}: no location: {m}");
    }
}

#[test]
fn every_range_names_key_value_and_range() {
    let cases: &[(&str, &str, &str, &str)] = &[
        ("fit", "lambda", "-1.0", "finite, >= 0"),
        ("fit", "w_max", "0.0", "> 0"),
        ("fit", "work_width", "3", "even, 2..=1024"),
        ("output", "workers", "0", "1..=256"),
        ("output", "queue", "5000", "1..=4096"),
        ("output", "exposure", "nan", "finite"),
        ("demux", "max_reuse_cycles", "0", "1..=1000"),
        ("env", "yaw_deg", "inf", "finite"),
        ("env", "spin_deg_per_s", "1e9", "36000"),
    ];
    for (table, key, value, range) in cases {
        let m = err(table, key, value);
        assert!(
            m.contains(&format!("{table}.{key}")),
            "{table}.{key}: no key: {m}"
        );
        let shown = value.trim_start_matches('+');
        assert!(
            m.contains(shown) || m.contains(&shown.parse::<f64>().unwrap().to_string()),
            "{table}.{key}: no value: {m}"
        );
        assert!(m.contains(range), "{table}.{key}: no range: {m}");
    }
}

#[test]
fn source_keys_of_the_other_kind_are_refused() {
    // A device key with a recording, and a recording key with a device.
    let m = err("source", "width", "64");
    assert!(m.contains("source.width") && m.contains("device"), "{m}");
    let text = "[source]\ndevice = \"/dev/video0\"\nwidth = 64\nheight = 64\nfps = 100\nrealtime = true\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nphase = \"tracking\"\n";
    let e = RunFile::parse(text, Path::new("cam.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("source.realtime") && e.contains("recording"),
        "{e}"
    );
    // A camera delivers no labels.
    let text = text
        .replace("realtime = true\n", "")
        .replace("tracking", "labels");
    let e = RunFile::parse(&text, Path::new("cam.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("demux.phase") && e.contains("tracking"), "{e}");
    // A camera needs its frame size.
    let text = text
        .replace("width = 64\n", "")
        .replace("labels", "tracking");
    let e = RunFile::parse(&text, Path::new("cam.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("source.width") && e.contains("missing"), "{e}");
}

#[test]
fn genicam_keys_are_checked_before_the_camera_is_opened() {
    let cam = "[source]\ngenicam = \"127.0.0.1\"\nfps = 1000.0\ntracking_period = 21\n";
    let rest = "[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nphase = \"tracking\"\n";
    let parse = |text: String| RunFile::parse(&text, Path::new("gige.toml")).map(|_| ());
    // Features set in document order, each with the value's type.
    let text = format!("{cam}[source.features]\nTriggerMode = \"On\"\nExposureTime = 800.0\nWidth = 1920\nReverseX = false\n{rest}");
    let run = RunFile::parse(&text, Path::new("gige.toml")).unwrap();
    let names: Vec<&str> = run
        .source
        .features
        .iter()
        .map(|(k, _)| k.as_str())
        .collect();
    assert_eq!(names, ["TriggerMode", "ExposureTime", "Width", "ReverseX"]);
    assert_eq!(
        run.source.features[2].1,
        relume_genicam::FeatureValue::Int(1920)
    );
    // A feature value that is not a scalar names the feature.
    let e = parse(format!("{cam}[source.features]\nWidth = [1920]\n{rest}")).unwrap_err();
    assert!(e.to_string().contains("Width"), "{e}");
    // Features, resend and the buffer count belong to a GenICam camera, in range.
    let e = parse(format!("{cam}buffers = 1\n{rest}"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("source.buffers") && e.contains("2..=256"), "{e}");
    let e = parse(BASE.replace("[source]\n", "[source]\npacket_resend = false\n"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("source.packet_resend") && e.contains("genicam"),
        "{e}"
    );
    // A camera delivers no labels, and cannot be smoothed over the whole sequence.
    let e = parse(format!(
        "{cam}[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n"
    ))
    .unwrap_err()
    .to_string();
    assert!(e.contains("demux.phase"), "{e}");
    let e = parse(format!(
        "{cam}{rest}[fit]\nmethod = \"paper\"\ntemporal = \"smoother\"\n"
    ))
    .unwrap_err()
    .to_string();
    assert!(e.contains("fit.temporal") && e.contains("camera"), "{e}");
    // With a device as well: one source only.
    let e = parse(format!("{cam}device = \"/dev/video0\"\n{rest}"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("genicam"), "{e}");
}

/// Without the `genicam` feature, a GenICam run file parses and the run says how to get it.
#[cfg(not(feature = "genicam"))]
#[test]
fn a_genicam_source_without_the_feature_says_how_to_build_it() {
    let dir = tempfile::tempdir().unwrap();
    let rf = dir.path().join("gige.toml");
    std::fs::write(
        &rf,
        "[source]\ngenicam = \"127.0.0.1\"\nfps = 1000.0\ntracking_period = 21\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nphase = \"tracking\"\n[output]\nsink = \"exr:out\"\n",
    )
    .unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("process")
        .arg(&rf)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("--features genicam") && err.contains("libaravis-dev"),
        "{err}"
    );
}

#[test]
fn the_shipped_run_files_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/runs");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            RunFile::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 4, "{n} run files");
}
