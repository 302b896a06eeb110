//! `cargo xtask test`: setup, then the checks CI runs (format, clippy, tests, the upstream
//! check), stopping at the first failure.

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

/// The checks, in order: a name for messages and the cargo arguments (format, lint, tests, the
/// documentation with rustdoc's warnings as errors).
///
/// Clippy and the tests cover every crate and feature, since setup has fetched the native
/// libraries; `--skip-torch` leaves out `vpr-train`, the one crate that links libtorch.
fn steps(skip_torch: bool) -> Vec<(&'static str, Vec<&'static str>)> {
    let features: &[&str] = if skip_torch {
        &["--exclude", "vpr-train", "--all-features"]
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
        // What the README promises besides the tests: the API documentation has no broken
        // links or other rustdoc warnings.
        (
            "doc",
            with(
                &["doc", "--no-deps", "--workspace"],
                &["--config", "build.rustdocflags=[\"-D\", \"warnings\"]"],
            ),
        ),
    ]
}

/// Runs setup, then each step of [`steps`] through `$CARGO`, then (unless `--skip-torch`, which
/// leaves out what `vpr train` needs) the upstream check of [`crate::upstream`].
pub fn run(root: &std::path::Path, args: &TestArgs) -> Result<()> {
    println!("xtask test: step setup");
    let env = setup::run(&args.setup).context("step setup failed")?;
    for (name, cargo_args) in steps(args.setup.skip_torch) {
        println!("xtask test: step {name}: cargo {}", cargo_args.join(" "));
        cmd::run(&mut cmd::cargo(&cargo_args, &env))
            .with_context(|| format!("step {name} failed"))?;
    }
    if !args.setup.skip_torch {
        match crate::shared_dir(root)? {
            Some(shared) => {
                println!("xtask test: step upstream-check");
                crate::upstream::run(root, &shared).context("step upstream-check failed")?;
            }
            None => println!("xtask test: step upstream-check not run: no ../shared/upstream"),
        }
    }
    println!("xtask test: all steps passed");
    Ok(())
}
