//! The build script of `vpr-train`, the one crate that links libtorch: it gives its binaries,
//! tests and benches an rpath to `$LIBTORCH/lib`, which torch-sys does not set, so that the
//! loader finds this libtorch's libc10 and libtorch_cpu rather than another one or none. Kept
//! beside the workspace rather than in the crate so that a second crate that links libtorch
//! shares it.

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Some(dir) = std::env::var_os("LIBTORCH") {
        let lib = std::path::Path::new(&dir).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}
