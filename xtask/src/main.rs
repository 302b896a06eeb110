//! `cargo xtask`: the project's automation (native dependencies, the checks, reproducing results).
//!
//! Run it through the alias in `.cargo/config.toml`: `cargo xtask setup`, `cargo xtask test`,
//! `cargo xtask reproduce`. It links no heavy crates, so it builds in seconds on a fresh clone.

mod cmd;
mod python;
mod report_check;
mod reproduce;
mod setup;
mod stages;
mod test;
mod upstream;
mod util;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, Result};
use clap::{Parser, Subcommand};

/// Command line of `cargo xtask`.
#[derive(Debug, Parser)]
#[command(
    name = "cargo xtask",
    about = "Automation for the visual place recognition toolkit"
)]
struct Cli {
    /// What to do.
    #[command(subcommand)]
    command: Command,
}

/// The subcommands of `cargo xtask`.
#[derive(Debug, Subcommand)]
enum Command {
    /// Fetch what cargo cannot (onnxruntime, the open-nsfw model, a CPU libtorch) into a cache
    /// outside the clone, and write `<cache>/env.sh`.
    Setup(setup::SetupArgs),
    /// Run setup, then `cargo fmt --check`, `cargo clippy -D warnings`, `cargo test`, the
    /// documentation, the Python module's tests and the upstream check.
    Test(test::TestArgs),
    /// Build the Python module's wheel, install it into a fresh venv and run its tests, the
    /// quickstart example, mypy and stubtest (under `target/python/`).
    Python(setup::SetupArgs),
    /// Reproduce an experiment end to end with the release `vpr` binary.
    Reproduce(reproduce::ReproduceArgs),
    /// Reproduce `default` from the shared mirror and from the public archives served on
    /// 127.0.0.1, in sandboxes, and require byte-identical reports.
    UpstreamCheck,
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// Parses the command line, moves to the project root and runs the subcommand.
fn run() -> Result<()> {
    let cli = Cli::parse();
    let root = project_root();
    std::env::set_current_dir(&root)
        .with_context(|| format!("cannot change directory to {}", root.display()))?;
    match cli.command {
        Command::Setup(args) => setup::run(&args).map(|_| ()),
        Command::Test(args) => test::run(&root, &args),
        Command::Python(args) => {
            let env = setup::run(&args)?;
            python::run(&root, &env)
        }
        Command::Reproduce(args) => reproduce::run(&root, &args),
        Command::UpstreamCheck => match shared_dir(&root)? {
            Some(shared) => upstream::run(&root, &shared),
            None => {
                anyhow::bail!("no shared fixtures (set VPR_SHARED to the folder holding upstream/)")
            }
        },
    }
}

/// The shared fixtures folder (`$VPR_SHARED`, else `../shared`) if it holds `upstream/`; under
/// CI its absence is an error, elsewhere `None`.
pub fn shared_dir(root: &Path) -> Result<Option<PathBuf>> {
    let dir = std::env::var_os("VPR_SHARED")
        .filter(|v| !v.is_empty())
        .map_or_else(|| root.join("../shared"), PathBuf::from);
    if dir.join("upstream").is_dir() {
        return Ok(Some(reproduce::absolute(&dir)));
    }
    if std::env::var_os("CI").is_some() {
        anyhow::bail!(
            "shared fixtures not found at {} (set VPR_SHARED)",
            dir.display()
        );
    }
    Ok(None)
}

/// The project root: the parent of this crate's manifest directory, fixed at compile time.
fn project_root() -> PathBuf {
    let manifest_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest_dir.parent().unwrap_or(manifest_dir).to_path_buf()
}
