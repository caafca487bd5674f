//! A private network for a fake camera: runs the current test or bench binary again inside a
//! network namespace of its own with only loopback up (`unshare --net`, then `ip link set lo up`),
//! so that GigE Vision discovery, which broadcasts on every interface, never leaves the machine.
//! Needs root (or the capability to create namespaces) and util-linux's `unshare`.

use std::process::{Command, Output};

/// The variable that marks the binary's second run, inside the namespace.
const INSIDE: &str = "RELUME_NETNS";

/// Whether this process already runs inside the private network.
#[must_use]
pub fn inside() -> bool {
    std::env::var_os(INSIDE).is_some()
}

/// Runs the current executable again with `args` inside a private network with only loopback
/// up, and returns its output.
///
/// # Panics
/// When `unshare` cannot be run at all.
#[must_use]
pub fn rerun(args: &[&str]) -> Output {
    let exe = std::env::current_exe().expect("the current executable");
    let quoted: Vec<String> = args.iter().map(|a| format!("'{a}'")).collect();
    let script = format!(
        "ip link set lo up && exec '{}' {}",
        exe.display(),
        quoted.join(" ")
    );
    Command::new("unshare")
        .args(["--net", "--", "sh", "-c", &script])
        .env(INSIDE, "1")
        .output()
        .expect("unshare (util-linux) runs")
}

/// For a test: true inside the private network (run the test's body); outside, runs the test
/// `exact_name` (its full path in the test binary) there and asserts that it ran and passed,
/// then returns false.
///
/// # Panics
/// When the test failed or did not run inside the namespace.
#[must_use]
pub fn in_private_network(exact_name: &str) -> bool {
    if inside() {
        return true;
    }
    let out = rerun(&["--exact", exact_name, "--ignored", "--nocapture"]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "in the namespace:\n{text}");
    assert!(text.contains("1 passed"), "the inner test ran:\n{text}");
    false
}
