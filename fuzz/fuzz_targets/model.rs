//! The project's own model file: `vpr_classifier::Classifier::from_bytes` (safetensors), and a
//! prediction with whatever model it accepts.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use ndarray::Array1;
use vpr_classifier::Classifier;

fuzz_target!(|data: &[u8]| {
    if let Ok(c) = Classifier::from_bytes(Path::new("m.safetensors"), data) {
        let n = c.pca.input_dim();
        if n <= 1 << 16 {
            let q = Array1::<f32>::zeros(n);
            let _ = c.predict(q.view(), q.view());
        }
        let _ = c.to_bytes();
    }
});
