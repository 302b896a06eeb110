//! `cargo xtask test`: setup, then the checks CI runs (format, clippy, tests, the Python module's
//! tests, the upstream check), stopping at the first failure.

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
/// libraries; `--skip-torch` leaves out `vpr-train`, the one crate that links libtorch, and
/// the tests of `vpr-tests`, whose end-to-end runs train through `vpr train`.
fn steps(skip_torch: bool) -> Vec<(&'static str, Vec<&'static str>)> {
    let features: &[&str] = if skip_torch {
        &["--exclude", "vpr-train", "--all-features"]
    } else {
        &["--all-features"]
    };
    let with = |head: &[&'static str], tail: &[&'static str]| [head, features, tail].concat();
    let tested: &[&str] = if skip_torch {
        &["--exclude", "vpr-tests"]
    } else {
        &[]
    };
    vec![
        ("fmt", vec!["fmt", "--all", "--", "--check"]),
        (
            "clippy",
            with(
                &["clippy", "--workspace", "--all-targets"],
                &["--", "-D", "warnings"],
            ),
        ),
        ("test", with(&["test", "--workspace"], tested)),
        // Run again under `VPR_SIMD=scalar` (see `run`): the kernels' plain paths.
        (
            SCALAR_STEP,
            vec!["test", "-p", "vpr-descriptors", "--all-features"],
        ),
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

/// The step that runs `vpr-descriptors`' tests with every kernel's scalar path forced.
const SCALAR_STEP: &str = "test, scalar kernels";

/// The instruction sets `vpr-descriptors`' kernels dispatch on, as `/proc/cpuinfo` names them.
const KERNEL_FEATURES: &[&str] = &[
    "ssse3", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "amx_tile", "amx_bf16",
];

/// The [`KERNEL_FEATURES`] missing from `cpuinfo`'s first `flags` line: on such a processor the
/// kernels that need them take their scalar path in both test runs, and only that is tested.
fn lacking(cpuinfo: &str) -> Vec<&'static str> {
    let flags: Vec<&str> = cpuinfo
        .lines()
        .find_map(|line| line.strip_prefix("flags"))
        .and_then(|rest| rest.split_once(':'))
        .map(|(_, flags)| flags.split_whitespace().collect())
        .unwrap_or_default();
    KERNEL_FEATURES
        .iter()
        .copied()
        .filter(|f| !flags.contains(f))
        .collect()
}

/// Runs setup, then each step of [`steps`] through `$CARGO`, then (unless `--skip-torch`, which
/// leaves out what `vpr train` needs) the Python module's tests ([`crate::python`]) and the
/// upstream check of [`crate::upstream`].
pub fn run(root: &std::path::Path, args: &TestArgs) -> Result<()> {
    println!("xtask test: step setup");
    let env = setup::run(&args.setup).context("step setup failed")?;
    if args.setup.skip_torch {
        println!(
            "xtask test: --skip-torch: vpr-train, the end-to-end tests of vpr-tests (they run `vpr train`) and the upstream check are not run"
        );
    }
    for (name, cargo_args) in steps(args.setup.skip_torch) {
        println!("xtask test: step {name}: cargo {}", cargo_args.join(" "));
        let mut env = env.clone();
        if name == SCALAR_STEP {
            env.set("VPR_SIMD", "scalar");
            match std::fs::read_to_string("/proc/cpuinfo").map(|info| lacking(&info)) {
                Ok(missing) if missing.is_empty() => println!(
                    "xtask test: this processor has every kernel path's instructions ({}); each was tested in the step before",
                    KERNEL_FEATURES.join(", ")
                ),
                Ok(missing) => println!(
                    "xtask test: this processor lacks {}: the kernels that need them were tested on their scalar paths only",
                    missing.join(", ")
                ),
                Err(e) => {
                    println!("xtask test: cannot read /proc/cpuinfo ({e}): kernel paths not listed")
                }
            }
        }
        cmd::run(&mut cmd::cargo(&cargo_args, &env))
            .with_context(|| format!("step {name} failed"))?;
    }
    if args.setup.skip_torch {
        println!(
            "xtask test: --skip-torch: the Python step (its tests run `vpr train`) is not run"
        );
    } else {
        println!("xtask test: step python");
        crate::python::run(root, &env).context("step python failed")?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skip_torch_leaves_out_what_needs_libtorch_and_nothing_else() {
        let args = |name: &str, skip: bool| {
            steps(skip)
                .into_iter()
                .find(|(n, _)| *n == name)
                .map(|(_, a)| a)
                .unwrap()
        };
        assert!(!args("test", false).contains(&"--exclude"));
        let test = args("test", true);
        for excluded in ["vpr-train", "vpr-tests"] {
            assert!(
                test.windows(2).any(|w| w == ["--exclude", excluded]),
                "{test:?}"
            );
        }
        let clippy = args("clippy", true);
        assert!(clippy.windows(2).any(|w| w == ["--exclude", "vpr-train"]));
        assert!(!clippy.contains(&"vpr-tests"), "{clippy:?}");
    }

    #[test]
    fn lacking_lists_the_kernel_features_absent_from_the_flags() {
        let info = "processor\t: 0\nflags\t\t: fpu sse2 ssse3 avx2 fma avx512f\n\nprocessor\t: 1\nflags\t\t: fpu\n";
        assert_eq!(
            lacking(info),
            ["avx512dq", "avx512bw", "amx_tile", "amx_bf16"]
        );
        assert_eq!(lacking(""), KERNEL_FEATURES);
    }
}
