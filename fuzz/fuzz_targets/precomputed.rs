//! VPR-Bench precomputed technique outputs (`precomputed_data_corrected.npy`).
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = vpr_data::precomputed_from_bytes(Path::new("pre.npy"), data.to_vec());
});
