//! `cargo xtask test`: setup, then the checks CI runs (format, clippy, tests), stopping at the
//! first failure.

use anyhow::{Context as _, Result};

use crate::cmd;
use crate::setup::{self, SetupArgs};

/// Options of `cargo xtask test`.
#[derive(Debug, Clone, clap::Args)]
pub struct TestArgs {
    /// Options passed on to setup.
    #[command(flatten)]
    pub setup: SetupArgs,
}

/// The checks, in order: a name for messages and the cargo arguments.
///
/// Clippy and the tests cover every feature (ONNX Runtime, libtorch training), since setup has
/// fetched their native libraries; with `--skip-torch` the libtorch feature is left out.
fn steps(skip_torch: bool) -> Vec<(&'static str, Vec<&'static str>)> {
    let features: &[&str] = if skip_torch {
        &["--features", "vpr-descriptors/onnx"]
    } else {
        &["--all-features"]
    };
    let with = |head: &[&'static str], tail: &[&'static str]| [head, features, tail].concat();
    vec![
        ("fmt", vec!["fmt", "--all", "--", "--check"]),
        (
            "clippy",
            with(
                &["clippy", "--workspace", "--all-targets"],
                &["--", "-D", "warnings"],
            ),
        ),
        ("test", with(&["test", "--workspace"], &[])),
    ]
}

/// Runs setup and then each step of [`steps`] through `$CARGO`.
pub fn run(args: &TestArgs) -> Result<()> {
    println!("xtask test: step setup");
    let env = setup::run(&args.setup).context("step setup failed")?;
    for (name, cargo_args) in steps(args.setup.skip_torch) {
        println!("xtask test: step {name}: cargo {}", cargo_args.join(" "));
        cmd::run(&mut cmd::cargo(&cargo_args, &env))
            .with_context(|| format!("step {name} failed"))?;
    }
    println!("xtask test: all steps passed");
    Ok(())
}
