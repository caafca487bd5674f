//! `relume::process::RunFile::load` on an arbitrary run file (written to a temp file): never panics.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    thread_local! {
        static DIR: tempfile::TempDir = tempfile::tempdir().unwrap();
    }
    DIR.with(|d| {
        let p = d.path().join("run.toml");
        std::fs::write(&p, data).unwrap();
        let _ = relume::process::RunFile::load(&p);
    });
});
