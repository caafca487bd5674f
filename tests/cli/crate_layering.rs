//! The crate graph carries the layering: each workspace crate may depend only on the crates below
//! it, and the libraries stay free of the application's servers and command line. Read from
//! `cargo metadata` (the declared dependencies of every workspace package), so a grouped import or
//! a re-export cannot hide an edge.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// Workspace crates each crate may depend on (normal and build dependencies).
const ALLOWED: &[(&str, &[&str])] = &[
    ("relume-color", &[]),
    ("relume-pipeline", &["relume-color"]),
    ("relume-core", &["relume-color"]),
    // The simulator writes its captures in the runtime's recording format.
    ("relume-sim", &["relume-core", "relume-pipeline"]),
    // Studio captures become the runtime's frames through the camera model.
    ("relume-ingest", &["relume-color", "relume-pipeline"]),
    // A machine-vision camera's frames go through the same camera model as file captures.
    (
        "relume-genicam",
        &["relume-color", "relume-ingest", "relume-pipeline"],
    ),
    (
        "relume",
        &[
            "relume-color",
            "relume-core",
            "relume-genicam",
            "relume-ingest",
            "relume-pipeline",
            "relume-sim",
        ],
    ),
];

/// External crates a library must not depend on: the application's servers, command line and
/// terminal (they belong to `relume`).
const APP_ONLY: &[&str] = &[
    "axum",
    "tokio",
    "clap",
    "anyhow",
    "indicatif",
    "tungstenite",
    "ureq",
];

/// Exceptions to [`APP_ONLY`], each with its reason.
const EXCEPTIONS: &[(&str, &str, &str)] = &[(
    "relume-sim",
    "indicatif",
    "the simulator's long renders draw a progress bar with an ETA, on a terminal only",
)];

/// `package name -> [(dependency name, kind)]` for every workspace package.
fn declared() -> BTreeMap<String, Vec<(String, String)>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run cargo metadata");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let mut map = BTreeMap::new();
    for p in meta["packages"].as_array().unwrap() {
        let deps = p["dependencies"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| {
                let kind = d["kind"].as_str().unwrap_or("normal").to_string();
                (d["name"].as_str().unwrap().to_string(), kind)
            })
            .collect();
        map.insert(p["name"].as_str().unwrap().to_string(), deps);
    }
    map
}

#[test]
fn workspace_crates_depend_only_downwards() {
    let graph = declared();
    let allowed: BTreeMap<&str, BTreeSet<&str>> = ALLOWED
        .iter()
        .map(|(k, v)| (*k, v.iter().copied().collect()))
        .collect();
    let members: BTreeSet<&str> = allowed.keys().copied().collect();
    let mut bad = Vec::new();
    for (pkg, deps) in &graph {
        let Some(ok) = allowed.get(pkg.as_str()) else {
            bad.push(format!(
                "{pkg}: a workspace crate the layering table does not name"
            ));
            continue;
        };
        for (dep, kind) in deps {
            // Dev-dependencies are tests' business; they may reach any crate.
            if kind == "dev" {
                continue;
            }
            if members.contains(dep.as_str()) && !ok.contains(dep.as_str()) {
                bad.push(format!(
                    "{pkg} -> {dep} ({kind}): not allowed; {pkg} may use {ok:?}"
                ));
            }
            let excepted = EXCEPTIONS.iter().any(|(p, d, _)| p == pkg && d == dep);
            if pkg != "relume" && APP_ONLY.contains(&dep.as_str()) && !excepted {
                bad.push(format!(
                    "{pkg} -> {dep} ({kind}): servers and the CLI belong to `relume`"
                ));
            }
        }
    }
    for m in &members {
        if !graph.contains_key(*m) {
            bad.push(format!(
                "{m}: named in the layering table but not a workspace crate"
            ));
        }
    }
    assert!(
        bad.is_empty(),
        "forbidden dependencies:\n{}",
        bad.join("\n")
    );
}
