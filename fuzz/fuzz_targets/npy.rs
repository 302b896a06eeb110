//! `.npy` headers and bodies: every reader of `vpr_data::npy` on arbitrary bytes.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use ndarray::{Ix1, Ix2, IxDyn};
use vpr_data::npy::{read_array_from_bytes, read_matrix_f32_from_bytes};

fuzz_target!(|data: &[u8]| {
    let p = Path::new("fuzz.npy");
    let _ = read_matrix_f32_from_bytes(p, data.to_vec());
    let _ = read_array_from_bytes::<f32, IxDyn>(p, data.to_vec());
    let _ = read_array_from_bytes::<i64, Ix1>(p, data.to_vec());
    let _ = read_array_from_bytes::<u8, Ix2>(p, data.to_vec());
    let _ = read_array_from_bytes::<bool, Ix2>(p, data.to_vec());
});
