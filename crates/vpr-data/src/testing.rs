//! Locating the shared real-data fixtures (`../shared` beside the repository) from tests.
//!
//! Tests that read real datasets call [`shared_dir`]. Under CI (`CI` set) a missing folder is a
//! loud failure; on a developer's machine without the fixtures the test prints that it did not
//! run and returns.

use std::path::PathBuf;

/// The shared fixtures folder: `$VPR_SHARED`, else `../shared` beside the workspace.
///
/// Returns `None` (after printing why) when it is missing outside CI; panics under CI.
pub fn shared_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("VPR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared"));
    if dir.join("datasets").is_dir() && dir.join("vpr-bench").is_dir() {
        return Some(dir);
    }
    let msg = format!(
        "shared fixtures not found at {} (set VPR_SHARED to the folder holding datasets/ and vpr-bench/)",
        dir.display()
    );
    if std::env::var_os("CI").is_some() {
        panic!("{msg}");
    }
    eprintln!("not run: {msg}");
    None
}
