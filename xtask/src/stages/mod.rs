//! The stage runner of `cargo xtask reproduce` and the registry of experiments.
//!
//! An experiment is an ordered list of [`Stage`]s; each stage shells out to the release `vpr`
//! binary through [`Context::vpr`]. Later stages (describe, similarity, labels, train, predict,
//! evaluate, report) go in their own files here and are added to an experiment's list in
//! [`experiment`].

mod classifier;
mod vpr_bench;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{Context as _, Result, bail};

use crate::cmd::Env;
use crate::util::write_atomic;

/// What every stage may use.
#[derive(Debug, Clone)]
pub struct Context {
    /// Name of the experiment, also the folder name under `results/`.
    pub experiment: String,
    /// The release `vpr` binary.
    pub vpr: PathBuf,
    /// Where datasets live (`$VPR_DATA_ROOT`, else `data`), passed to `vpr --data-root`.
    pub data_root: PathBuf,
    /// VPR-Bench's files (`$VPR_BENCH_DIR`); `None`: VPR-Bench's archive unpacked in the cache
    /// (`vpr data source vpr-bench`).
    pub bench_dir: Option<PathBuf>,
    /// This experiment's results folder, `results/<experiment>`.
    pub results: PathBuf,
    /// Environment given to child processes unless already set.
    pub env: Env,
}

impl Context {
    /// A `vpr --data-root <data root>` command with the stage environment and no stdin.
    pub fn vpr(&self) -> Command {
        let mut command = Command::new(&self.vpr);
        command
            .arg("--data-root")
            .arg(&self.data_root)
            .stdin(Stdio::null());
        self.env.apply(&mut command);
        command
    }
}

/// The work a stage does.
pub type StageFn = Box<dyn Fn(&Context) -> Result<()>>;

/// One named step of an experiment.
pub struct Stage {
    /// Name used in progress and error messages.
    pub name: &'static str,
    /// The work.
    pub run: StageFn,
}

impl Stage {
    /// A stage named `name` doing `run`.
    pub fn new(name: &'static str, run: impl Fn(&Context) -> Result<()> + 'static) -> Self {
        Self {
            name,
            run: Box::new(run),
        }
    }
}

/// The known experiments.
pub const EXPERIMENTS: &[&str] = &["default", "paper", "vpr-bench-spedtest"];

/// The stages of the experiment `name`, in order.
pub fn experiment(name: &str) -> Result<Vec<Stage>> {
    match name {
        "vpr-bench-spedtest" => Ok(vec![
            Stage::new("data", vpr_bench::data_and_source),
            Stage::new("check", classifier::check),
            Stage::new("import", vpr_bench::import),
            Stage::new("recall", vpr_bench::recall),
            Stage::new("similarity", classifier::similarity),
            Stage::new("labels", classifier::labels),
            Stage::new("train", classifier::train),
            Stage::new("predict", classifier::predict),
            Stage::new("evaluate", classifier::evaluate),
            Stage::new("report", classifier::report),
        ]),
        "default" | "paper" => Ok(vec![
            Stage::new("data", vpr_bench::data),
            Stage::new("check", classifier::check),
            Stage::new("similarity", classifier::similarity),
            Stage::new("labels", classifier::labels),
            Stage::new("train", classifier::train),
            Stage::new("predict", classifier::predict),
            Stage::new("evaluate", classifier::evaluate),
            Stage::new("online", classifier::online),
            Stage::new("report", classifier::report),
        ]),
        _ => bail!(
            "unknown experiment {name} (known: {})",
            EXPERIMENTS.join(", ")
        ),
    }
}

/// Runs `stages` in order, timing each, and stops at the first failure naming the stage. The
/// time of every finished stage goes to `stage-times.json` in the results folder before the
/// next starts, so the report stage can show the ones before it.
pub fn run_all(ctx: &Context, stages: &[Stage]) -> Result<()> {
    let names: Vec<&str> = stages.iter().map(|stage| stage.name).collect();
    println!("experiment {}: stages {}", ctx.experiment, names.join(", "));
    let mut times = Vec::new();
    for stage in stages {
        println!("stage {}: running", stage.name);
        let start = Instant::now();
        (stage.run)(ctx).with_context(|| format!("stage {} failed", stage.name))?;
        let seconds = start.elapsed().as_secs_f64();
        println!("stage {}: done in {seconds:.1}s", stage.name);
        times.push(serde_json::json!({ "stage": stage.name, "seconds": seconds }));
        std::fs::create_dir_all(&ctx.results)
            .with_context(|| format!("cannot create {}", ctx.results.display()))?;
        let mut text = serde_json::to_string_pretty(&times)?;
        text.push('\n');
        write_atomic(&ctx.results.join("stage-times.json"), text.as_bytes())?;
    }
    Ok(())
}

/// Whether `output` exists and was modified after `input`.
pub fn is_fresh(output: &Path, input: &Path) -> Result<bool> {
    let Ok(output_meta) = std::fs::metadata(output) else {
        return Ok(false);
    };
    let input_time = std::fs::metadata(input)
        .and_then(|meta| meta.modified())
        .with_context(|| format!("cannot read the modification time of {}", input.display()))?;
    let output_time = output_meta
        .modified()
        .with_context(|| format!("cannot read the modification time of {}", output.display()))?;
    Ok(output_time > input_time)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::RefCell;
    use std::rc::Rc;

    fn context() -> Context {
        Context {
            experiment: "x".into(),
            vpr: PathBuf::from("/nonexistent/vpr"),
            data_root: PathBuf::from("data"),
            bench_dir: Some(PathBuf::from("bench")),
            results: PathBuf::from("results/x"),
            env: Env::default(),
        }
    }

    #[test]
    fn runs_in_order_and_stops_at_the_first_failure() {
        let log = Rc::new(RefCell::new(Vec::new()));
        let (a, b, c) = (log.clone(), log.clone(), log.clone());
        let stages = vec![
            Stage::new("one", move |_| {
                a.borrow_mut().push("one");
                Ok(())
            }),
            Stage::new("two", move |_| {
                b.borrow_mut().push("two");
                bail!("boom")
            }),
            Stage::new("three", move |_| {
                c.borrow_mut().push("three");
                Ok(())
            }),
        ];
        let dir = tempfile::tempdir().unwrap();
        let mut ctx = context();
        ctx.results = dir.path().join("results/x");
        let err = run_all(&ctx, &stages).unwrap_err();
        assert_eq!(format!("{err:#}"), "stage two failed: boom");
        assert_eq!(*log.borrow(), ["one", "two"]);
        // Only the finished stage has a time.
        let times: serde_json::Value =
            serde_json::from_slice(&std::fs::read(ctx.results.join("stage-times.json")).unwrap())
                .unwrap();
        assert_eq!(times.as_array().unwrap().len(), 1);
        assert_eq!(times[0]["stage"], "one");
    }

    #[test]
    fn known_and_unknown_experiments() {
        let names = |name: &str| -> Vec<&str> {
            experiment(name).unwrap().iter().map(|s| s.name).collect()
        };
        assert_eq!(
            names("vpr-bench-spedtest"),
            [
                "data",
                "check",
                "import",
                "recall",
                "similarity",
                "labels",
                "train",
                "predict",
                "evaluate",
                "report"
            ]
        );
        assert_eq!(
            names("default"),
            [
                "data",
                "check",
                "similarity",
                "labels",
                "train",
                "predict",
                "evaluate",
                "online",
                "report"
            ]
        );
        let err = experiment("nope").err().unwrap();
        assert_eq!(
            format!("{err:#}"),
            "unknown experiment nope (known: default, paper, vpr-bench-spedtest)"
        );
    }

    #[test]
    fn freshness_follows_modification_times() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in");
        let output = dir.path().join("out");
        std::fs::write(&input, b"i").unwrap();
        assert!(!is_fresh(&output, &input).unwrap());
        std::fs::write(&output, b"o").unwrap();
        let old = std::time::SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_000_000);
        std::fs::File::options()
            .write(true)
            .open(&input)
            .unwrap()
            .set_modified(old)
            .unwrap();
        assert!(is_fresh(&output, &input).unwrap());
        std::fs::File::options()
            .write(true)
            .open(&output)
            .unwrap()
            .set_modified(old)
            .unwrap();
        assert!(!is_fresh(&output, &input).unwrap());
    }
}
