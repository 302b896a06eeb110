//! `cargo xtask reproduce`: setup, build the release `vpr` binary, then run an experiment's stages.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};

use crate::cmd;
use crate::setup::{self, SetupArgs};
use crate::stages::{self, Context};

/// Whether reproduce skips the CPU libtorch in setup: it does not, since `vpr train` runs
/// `vpr-train`, which links it.
const SKIP_TORCH: bool = false;

/// The experiment run when none is named.
const DEFAULT_EXPERIMENT: &str = "default";

/// Options of `cargo xtask reproduce`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReproduceArgs {
    /// The experiment to reproduce.
    #[arg(long, default_value = DEFAULT_EXPERIMENT)]
    pub experiment: String,
}

/// Runs setup, builds `vpr` and runs the stages of the chosen experiment.
pub fn run(root: &Path, args: &ReproduceArgs) -> Result<()> {
    // Fail on an unknown name before spending time on setup and the build.
    let stages = stages::experiment(&args.experiment)?;
    let mut env = setup_and_build()?;
    let mirror = root.join("../shared/datasets");
    if mirror.is_dir() {
        env.set_default("VPR_DATA_MIRROR", OsString::from(absolute(&mirror)));
    }
    let ctx = Context {
        experiment: args.experiment.clone(),
        vpr: vpr_binary(root),
        data_root: env_path("VPR_DATA_ROOT").unwrap_or_else(|| PathBuf::from("data")),
        bench_dir: env_path("VPR_BENCH_DIR"),
        results: PathBuf::from("results").join(&args.experiment),
        env,
    };
    stages::run_all(&ctx, &stages)?;
    println!(
        "reproduce: {} done, results in {}",
        args.experiment,
        ctx.results.display()
    );
    Ok(())
}

/// Runs setup (libtorch included: `vpr train` runs `vpr-train`, which links it) and builds the
/// release `vpr` and `vpr-train`; returns the environment setup provides.
pub fn setup_and_build() -> Result<crate::cmd::Env> {
    let env = setup::run(&SetupArgs {
        skip_torch: SKIP_TORCH,
    })
    .context("setup failed")?;
    println!("reproduce: building vpr (cargo build --release -p vpr-cli -p vpr-train)");
    cmd::run(&mut cmd::cargo(
        ["build", "--release", "-p", "vpr-cli", "-p", "vpr-train"],
        &env,
    ))
    .context("building vpr failed")?;
    Ok(env)
}

/// The release `vpr` binary in cargo's target folder.
pub fn vpr_binary(root: &Path) -> PathBuf {
    let target_dir = std::env::var_os("CARGO_TARGET_DIR")
        .filter(|dir| !dir.is_empty())
        .map_or_else(|| root.join("target"), PathBuf::from);
    absolute(&target_dir.join("release").join("vpr"))
}

/// A path from the environment, if set and non-empty.
fn env_path(name: &str) -> Option<PathBuf> {
    std::env::var_os(name)
        .filter(|value| !value.is_empty())
        .map(PathBuf::from)
}

/// `path` made absolute against the current folder (the project root), with `..` resolved when
/// the path exists.
pub fn absolute(path: &Path) -> PathBuf {
    std::fs::canonicalize(path)
        .or_else(|_| std::path::absolute(path))
        .unwrap_or_else(|_| path.to_path_buf())
}
