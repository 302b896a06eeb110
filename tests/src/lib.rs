//! Helpers for the end-to-end tests: running the real `vpr` binary and finding the shared data.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `vpr` binary built for this test run: `$VPR_BIN`, else beside the test executable in
/// cargo's target folder (`cargo test --workspace` builds it for `vpr-cli`'s own tests).
pub fn vpr_bin() -> PathBuf {
    if let Some(bin) = std::env::var_os("VPR_BIN") {
        return PathBuf::from(bin);
    }
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/test-hash → target/<profile>/vpr
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    let bin = profile_dir.join("vpr");
    assert!(
        bin.is_file(),
        "{} not found: build it first (cargo build -p vpr-cli) or set VPR_BIN",
        bin.display()
    );
    bin
}

/// The shared fixtures folder: `$VPR_SHARED`, else `../shared` beside the workspace; `None`
/// (after saying so) outside CI when it is missing, a panic under CI.
pub fn shared_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("VPR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"));
    if dir.join("datasets").is_dir() {
        return Some(dir);
    }
    let msg = format!(
        "shared fixtures not found at {} (set VPR_SHARED)",
        dir.display()
    );
    assert!(std::env::var_os("CI").is_none(), "{msg}");
    eprintln!("not run: {msg}");
    None
}

/// Runs `vpr` with `args` in `cwd`, with the project's manifests and no data-root override
/// from the environment; panics with its stderr unless it succeeds.
pub fn run_vpr(args: &[&str], cwd: &Path) -> Output {
    let out = Command::new(vpr_bin())
        .args(args)
        .current_dir(cwd)
        .env(
            "VPR_MANIFESTS",
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests"),
        )
        .env_remove("VPR_DATA_ROOT")
        .env_remove("VPR_DATA_MIRROR")
        .output()
        .expect("vpr runs");
    assert!(
        out.status.success(),
        "vpr {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}
