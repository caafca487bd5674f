//! `relume::envmap::io::load_hdr_bytes` on arbitrary bytes: never panics; a loaded map is finite and
//! non-negative. The last byte picks the options (non-finite policy, aspect rule).
#![no_main]
use libfuzzer_sys::fuzz_target;
use relume::envmap::io::{load_hdr_bytes, LoadOptions, NonFinitePolicy};

fuzz_target!(|data: &[u8]| {
    let k = data.last().copied().unwrap_or(0);
    let opts = LoadOptions {
        non_finite: if k & 1 == 0 {
            NonFinitePolicy::Reject
        } else {
            NonFinitePolicy::Zero
        },
        any_aspect: k & 2 != 0,
    };
    if let Ok((m, _)) = load_hdr_bytes(data, std::path::Path::new("fuzz.hdr"), &opts) {
        assert!(m
            .pixels()
            .iter()
            .flatten()
            .all(|v| v.is_finite() && *v >= 0.0));
    }
});
