//! `cargo xtask python`: the Python module built into a wheel with maturin, installed into a
//! fresh venv, and tested there: pytest on the shared data, the quickstart example, mypy over
//! the example against the wheel's stubs, and mypy's stubtest of the stubs against the
//! module. Everything lives under `target/python/` (git-ignored): a venv holding maturin, the
//! wheel, and the test venv made anew each run.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context as _, Result};

use crate::cmd::{self, Env};

/// The Python packages the build uses, pinned so a run is the same on every machine; pip
/// fetches them from PyPI (or its cache).
const BUILD_PACKAGES: &[&str] = &["maturin==1.16.0"];
/// The packages the tests use beside the wheel, pinned likewise.
const TEST_PACKAGES: &[&str] = &[
    "numpy==2.4.6",
    "pillow==13.0.0",
    "pytest==9.2.0",
    "mypy==2.5.0",
];

/// The package's folder, relative to the workspace root.
const PACKAGE: &str = "bindings/vpr-python";

/// `python3 -m venv` at `dir` (recreated when `fresh`), with `packages` installed.
fn venv(dir: &Path, fresh: bool, packages: &[&str]) -> Result<PathBuf> {
    let python = dir.join("bin/python");
    if fresh || !python.is_file() {
        let mut make = Command::new("python3");
        make.args(["-m", "venv", "--clear"]).arg(dir);
        cmd::run(&mut make).context("cannot make a venv (Debian: apt-get install python3-venv)")?;
    }
    let mut pip = Command::new(&python);
    pip.args([
        "-m",
        "pip",
        "install",
        "--quiet",
        "--disable-pip-version-check",
        "--progress-bar",
        "off",
    ])
    .args(packages);
    cmd::run(&mut pip)?;
    Ok(python)
}

/// The one wheel in `dir`.
fn the_wheel(dir: &Path) -> Result<PathBuf> {
    let wheels: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "whl"))
        .collect();
    match wheels.as_slice() {
        [one] => Ok(one.clone()),
        _ => anyhow::bail!("expected one wheel in {}, found {wheels:?}", dir.display()),
    }
}

/// Builds the wheel (release, as users get it), installs it into a fresh venv, and runs the
/// tests, the quickstart and mypy there. `vpr` (the debug binaries, which the tests compare
/// with) is built first; `env` is setup's.
pub fn run(root: &Path, env: &Env) -> Result<()> {
    let dir = root.join("target/python");
    println!("xtask python: building vpr and vpr-train (the tests compare with them)");
    cmd::run(&mut cmd::cargo(
        ["build", "-p", "vpr-cli", "-p", "vpr-train"],
        env,
    ))?;
    let build_python = venv(&dir.join("build-venv"), false, BUILD_PACKAGES)?;
    let wheels = dir.join("wheels");
    if wheels.exists() {
        std::fs::remove_dir_all(&wheels)
            .with_context(|| format!("cannot remove {}", wheels.display()))?;
    }
    println!("xtask python: building the wheel with maturin");
    let mut maturin = Command::new(dir.join("build-venv/bin/maturin"));
    maturin
        .args(["build", "--release", "--compatibility", "linux", "-m"])
        .arg(root.join(PACKAGE).join("Cargo.toml"))
        .arg("-o")
        .arg(&wheels)
        .arg("-i")
        .arg(&build_python);
    env.apply(&mut maturin);
    cmd::run(&mut maturin)?;
    let wheel = the_wheel(&wheels)?;
    println!(
        "xtask python: installing {} into a fresh venv",
        wheel.display()
    );
    let test_dir = dir.join("test-venv");
    let python = venv(&test_dir, true, TEST_PACKAGES)?;
    // As a user installs it: its requirements (numpy) resolved by pip, here already present.
    let mut install = Command::new(&python);
    install
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
        ])
        .arg(&wheel);
    cmd::run(&mut install)?;
    let in_venv = |program: &Path| {
        let mut c = Command::new(program);
        env.apply(&mut c);
        c.env("VPR_BIN", root.join("target/debug/vpr"))
            .env("VPR_REPO", root)
            .current_dir(root);
        c
    };
    println!("xtask python: pytest");
    let mut pytest = in_venv(&python);
    pytest
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
        .arg(root.join(PACKAGE).join("tests"));
    cmd::run(&mut pytest)?;
    let quickstart = root.join("examples/python/quickstart.py");
    println!("xtask python: {}", quickstart.display());
    let mut example = in_venv(&python);
    example.arg(&quickstart);
    cmd::run(&mut example)?;
    println!("xtask python: mypy --strict on the quickstart, against the wheel's stubs");
    let mut mypy = in_venv(&python);
    mypy.args(["-m", "mypy", "--strict", "--no-incremental"])
        .arg(&quickstart);
    cmd::run(&mut mypy)?;
    println!("xtask python: mypy's stubtest: the stubs against the module itself");
    let mut stubtest = in_venv(&python);
    stubtest
        .args(["-m", "mypy.stubtest", "vpr_toolkit", "--allowlist"])
        .arg(root.join(PACKAGE).join("stubtest-allowlist.txt"));
    cmd::run(&mut stubtest)?;
    Ok(())
}
