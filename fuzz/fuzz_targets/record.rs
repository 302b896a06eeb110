//! The artifact store's records: a record's JSON, then (after the first NUL byte) the data it
//! describes, checked and read as the store does.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use ndarray::IxDyn;
use vpr_project::ArtifactRecord;
use vpr_data::npy::read_array_from_bytes;

fuzz_target!(|data: &[u8]| {
    let split = data.iter().position(|&b| b == 0).unwrap_or(data.len());
    let (json, rest) = data.split_at(split);
    let body = rest.get(1..).unwrap_or(&[]);
    if let Ok(record) = ArtifactRecord::from_json(Path::new("a.npy.json"), json) {
        let _ = record.matches(&record.key, body);
        let _ = serde_json::to_vec(&record);
    }
    // The store reads the body only once the record matches; fuzzing can't forge a sha256, so
    // the body is read as well whatever the record says.
    let _ = read_array_from_bytes::<f32, IxDyn>(Path::new("a.npy"), body.to_vec());
});
