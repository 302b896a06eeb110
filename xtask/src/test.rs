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
const STEPS: &[(&str, &[&str])] = &[
    ("fmt", &["fmt", "--all", "--", "--check"]),
    (
        "clippy",
        &[
            "clippy",
            "--workspace",
            "--all-targets",
            "--",
            "-D",
            "warnings",
        ],
    ),
    ("test", &["test", "--workspace"]),
];

/// Runs setup and then each step of [`STEPS`] through `$CARGO`.
pub fn run(args: &TestArgs) -> Result<()> {
    println!("xtask test: step setup");
    let env = setup::run(&args.setup).context("step setup failed")?;
    for (name, cargo_args) in STEPS {
        println!("xtask test: step {name}: cargo {}", cargo_args.join(" "));
        cmd::run(&mut cmd::cargo(*cargo_args, &env))
            .with_context(|| format!("step {name} failed"))?;
    }
    println!("xtask test: all steps passed");
    Ok(())
}
