//! Running child processes: cargo through `$CARGO`, and any command with a readable failure.

use std::ffi::{OsStr, OsString};
use std::process::{Command, Output, Stdio};

use anyhow::{Context as _, Result, bail};

/// The cargo to run: `$CARGO` (set when running under `cargo run`), else `cargo` from `PATH`.
pub fn cargo_program() -> OsString {
    std::env::var_os("CARGO").unwrap_or_else(|| OsString::from("cargo"))
}

/// A `cargo` command with the given arguments and the extra environment applied.
pub fn cargo<I, S>(args: I, env: &Env) -> Command
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let mut command = Command::new(cargo_program());
    command.args(args);
    env.apply(&mut command);
    command
}

/// The `LIBTORCH` that `.cargo/unset.toml` gives every process cargo runs before setup (`cargo
/// xtask` itself included): a placeholder, not a user's choice.
pub const LIBTORCH_PLACEHOLDER: &str = "libtorch-not-found--run-cargo-xtask-setup";

/// Whether this process's environment sets `name` to a value of the user's: cargo's placeholder
/// `LIBTORCH` does not count, so that setup's path replaces it in the children.
fn set_by_user(name: &str) -> bool {
    match std::env::var_os(name) {
        None => false,
        Some(value) => !(name == "LIBTORCH" && value == LIBTORCH_PLACEHOLDER),
    }
}

/// Environment variables to give a child process unless the caller's environment sets them.
#[derive(Debug, Clone, Default)]
pub struct Env {
    vars: Vec<(String, OsString)>,
    forced: Vec<(String, OsString)>,
    removed: Vec<String>,
}

impl Env {
    /// Adds `name=value`; the first value given for a name wins.
    pub fn set_default(&mut self, name: &str, value: impl Into<OsString>) {
        if !self.vars.iter().any(|(existing, _)| existing == name) {
            self.vars.push((name.to_owned(), value.into()));
        }
    }

    /// Sets `name=value` whatever this process's environment says (a sandboxed run).
    pub fn set(&mut self, name: &str, value: impl Into<OsString>) {
        self.removed.retain(|n| n != name);
        self.forced.retain(|(n, _)| n != name);
        self.forced.push((name.to_owned(), value.into()));
    }

    /// Leaves `name` out of a child's environment, even if this process has it.
    pub fn remove(&mut self, name: &str) {
        self.forced.retain(|(n, _)| n != name);
        self.removed.push(name.to_owned());
    }

    /// Sets each default variable on `command` that is not already set in this process's
    /// environment (nor removed), then the forced ones, and removes the removed ones.
    pub fn apply(&self, command: &mut Command) {
        for (name, value) in &self.vars {
            let overridden =
                self.forced.iter().any(|(n, _)| n == name) || self.removed.contains(name);
            if !set_by_user(name) && !overridden {
                command.env(name, value);
            }
        }
        for (name, value) in &self.forced {
            command.env(name, value);
        }
        for name in &self.removed {
            command.env_remove(name);
        }
    }
}

/// A short rendering of a command for messages: program and arguments, space separated.
pub fn describe(command: &Command) -> String {
    let mut text = command.get_program().to_string_lossy().into_owned();
    for arg in command.get_args() {
        text.push(' ');
        text.push_str(&arg.to_string_lossy());
    }
    text
}

/// Runs `command` with inherited stdio and fails unless it exits with status 0.
pub fn run(command: &mut Command) -> Result<()> {
    let description = describe(command);
    let status = command
        .status()
        .with_context(|| format!("cannot run `{description}`"))?;
    if !status.success() {
        bail!("`{description}` failed: {status}");
    }
    Ok(())
}

/// Runs `command` capturing stdout (stderr is inherited) and fails unless it exits with 0.
pub fn output(command: &mut Command) -> Result<Output> {
    let description = describe(command);
    let output = command
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .output()
        .with_context(|| format!("cannot run `{description}`"))?;
    if !output.status.success() {
        bail!("`{description}` failed: {}", output.status);
    }
    Ok(output)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_placeholder_is_the_one_cargo_gives_before_setup() {
        let unset = include_str!("../../.cargo/unset.toml");
        assert!(
            unset.contains(&format!("LIBTORCH = \"{LIBTORCH_PLACEHOLDER}\"")),
            "{unset}"
        );
    }

    #[test]
    fn env_first_value_wins_and_process_env_is_kept() {
        let mut env = Env::default();
        env.set_default("XTASK_TEST_UNSET_VARIABLE", "first");
        env.set_default("XTASK_TEST_UNSET_VARIABLE", "second");
        env.set_default("PATH", "/nonexistent");
        let mut command = Command::new("true");
        env.apply(&mut command);
        let envs: Vec<_> = command.get_envs().collect();
        assert_eq!(
            envs,
            [(
                OsStr::new("XTASK_TEST_UNSET_VARIABLE"),
                Some(OsStr::new("first"))
            )]
        );
    }

    #[test]
    fn failures_name_the_command() {
        let err = run(Command::new("false").arg("x")).unwrap_err();
        assert_eq!(format!("{err:#}"), "`false x` failed: exit status: 1");
        let out = output(Command::new("echo").arg("hi")).unwrap();
        assert_eq!(out.stdout, b"hi\n");
    }
}
