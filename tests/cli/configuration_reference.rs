//! `docs/configuration.md` lists exactly the keys the run-file parser accepts, section by section.
//! The parser's own list comes from the typed config: a run file with an unknown key in a section
//! is refused with serde's "unknown field …, expected one of …", which names every field of that
//! section's type.

use relume::process::RunFile;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The keys of each `## [section]` table of the reference (`## top level` is the empty name).
fn documented() -> BTreeMap<String, BTreeSet<String>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("docs/configuration.md")).unwrap();
    let mut out: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut section: Option<String> = None;
    for line in text.lines() {
        if let Some(h) = line.strip_prefix("## ") {
            let h = h.trim();
            section = if h == "top level" {
                Some(String::new())
            } else if h.starts_with('[') {
                Some(h.to_string())
            } else {
                None
            };
            continue;
        }
        let Some(s) = &section else { continue };
        let Some(cell) = line.strip_prefix("| `") else {
            continue;
        };
        let key = cell.split('`').next().unwrap().to_string();
        out.entry(s.clone()).or_default().insert(key);
    }
    out
}

/// A run file whose `section` holds the unknown key `zz_not_a_key` (and the tables a parse
/// needs before it reaches that section's fields).
fn probe(section: &str) -> String {
    let bad = "zz_not_a_key = 1\n";
    if section.is_empty() {
        return bad.to_string();
    }
    format!("{section}\n{bad}")
}

/// The fields serde says the section takes.
fn accepted(section: &str) -> BTreeSet<String> {
    let text = probe(section);
    let err = match RunFile::parse(&text, Path::new("probe.toml")) {
        Ok(_) => panic!("{section}: an unknown key was accepted"),
        Err(e) => e.to_string(),
    };
    let list = err
        .split_once("expected one of ")
        .or_else(|| err.split_once("expected "))
        .unwrap_or_else(|| panic!("{section}: not an unknown-field error: {err}"))
        .1;
    list.split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect()
}

#[test]
fn the_reference_lists_every_run_file_key_and_no_other() {
    let docs = documented();
    assert!(
        docs.len() >= 8,
        "docs/configuration.md: too few sections found: {:?}",
        docs.keys()
    );
    let mut bad = Vec::new();
    for (section, keys) in &docs {
        let got = accepted(section);
        let name = if section.is_empty() {
            "top level"
        } else {
            section
        };
        for k in got.difference(keys) {
            bad.push(format!(
                "{name}: `{k}` is a run-file key the reference does not list"
            ));
        }
        for k in keys.difference(&got) {
            bad.push(format!(
                "{name}: `{k}` is listed but the parser does not take it"
            ));
        }
    }
    assert!(
        bad.is_empty(),
        "docs/configuration.md against the parser:\n{}",
        bad.join("\n")
    );
}
