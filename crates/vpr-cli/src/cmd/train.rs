//! `vpr train`: runs `vpr-train`, the program that trains the classifier with libtorch, with
//! this command's global options and the arguments given after `train`. Training is a program
//! of its own so that no other command pays libtorch's start-up (about 0.34 s and 100 MiB).

use std::ffi::OsString;
use std::os::unix::process::CommandExt as _;
use std::path::PathBuf;
use std::process::Command;

use anyhow::{Result, bail};
use clap::Args;
use vpr_cli::GlobalArgs;

/// The program `vpr train` runs.
const PROGRAM: &str = "vpr-train";

/// Arguments of `vpr train`: everything after `train`, passed on to `vpr-train` unread.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The options of `vpr-train` (`vpr train --help` lists them).
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "ARGS"
    )]
    args: Vec<OsString>,
}

/// `vpr-train` beside this executable (where cargo builds and installs both), else the name
/// alone, which the system looks up on `PATH`.
fn program() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|exe| Some(exe.parent()?.join(PROGRAM)))
        .filter(|path| path.is_file())
        .unwrap_or_else(|| PathBuf::from(PROGRAM))
}

/// Replaces this process with `vpr-train`; returns only when it cannot be started.
pub fn run(global: &GlobalArgs, args: TrainArgs) -> Result<()> {
    let program = program();
    let err = Command::new(&program)
        .args(global.to_args())
        .args(&args.args)
        .exec();
    if err.kind() == std::io::ErrorKind::NotFound {
        bail!(
            "`vpr train` runs {PROGRAM}, which is neither beside this vpr nor on PATH: build it \
             with `cargo build -p vpr-train` (after `cargo xtask setup`, which fetches libtorch) \
             or install it with `cargo install --path crates/vpr-train`"
        );
    }
    bail!("cannot run {}: {err}", program.display())
}
