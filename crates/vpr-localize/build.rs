//! Gives this crate's test and bench binaries an rpath to `$LIBTORCH/lib`: when the workspace
//! is built with every feature, `vpr-classifier`'s `train` links libtorch into them too, and
//! torch-sys sets no rpath (the same reason as `vpr-cli/build.rs`).

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Some(dir) = std::env::var_os("LIBTORCH") {
        let lib = std::path::Path::new(&dir).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}
