//! VPR-Bench ground-truth pickles (`ground_truth_new.npy`) and the project's CSV ground truth.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use vpr_data::{Gaps, GroundTruth};

fuzz_target!(|data: &[u8]| {
    if let Ok(gt) = GroundTruth::vpr_bench_from_bytes(Path::new("gt.npy"), data.to_vec()) {
        let n = gt.n_queries();
        let _ = gt.clone().bind(n, 1000, Gaps::Refuse);
        let _ = gt.bind(n, 1000, Gaps::Allow);
    }
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(gt) = GroundTruth::csv_from_str(Path::new("gt.csv"), text)
    {
        let n = gt.n_queries();
        let _ = gt.bind(n, 10, Gaps::Allow);
    }
});
