//! The recorded-stream manifest: `serde_json` into `Manifest`, `validate_manifest`, and for a
//! manifest that validates, `Recording::open` on a temp directory holding it (frame files missing:
//! an error naming the file). Never panics.
#![no_main]
use libfuzzer_sys::fuzz_target;
use relume_pipeline::recording::{validate_manifest, Manifest, Recording};

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = serde_json::from_slice::<Manifest>(data) {
        if validate_manifest(std::path::Path::new("manifest.json"), &m).is_ok() {
            let dir = tempfile::tempdir().unwrap();
            std::fs::write(dir.path().join("manifest.json"), data).unwrap();
            let _ = Recording::open(dir.path());
        }
    }
});
