//! The one build script of every crate whose binaries may link libtorch (`vpr-classifier`'s
//! `train`, directly or through feature unification when the workspace is built with every
//! feature): it gives them an rpath to `$LIBTORCH/lib`, which torch-sys does not set, so that the
//! loader finds this libtorch's libc10 and libtorch_cpu rather than another one or none. A
//! binary that does not link libtorch ignores the rpath.

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Some(dir) = std::env::var_os("LIBTORCH") {
        let lib = std::path::Path::new(&dir).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}
