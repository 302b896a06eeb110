//! What a program does before its first ONNX technique, for the tests and benches: names the
//! ONNX Runtime library, `$ORT_DYLIB_PATH` (which `cargo xtask setup` gives cargo) or else the
//! toolkit's cache, as the `vpr` binary does.

use std::path::PathBuf;

use vpr_descriptors::onnx::runtime;

/// The library named, which may be missing.
pub fn name_runtime() -> Option<PathBuf> {
    let path = std::env::var_os("ORT_DYLIB_PATH")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| runtime::cache_dir().map(|cache| runtime::in_cache(&cache)))?;
    runtime::use_library(&path).expect("the same library named in the whole process");
    Some(path)
}
