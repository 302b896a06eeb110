//! The classifier's and the report's stages of any experiment: labels, train, predict,
//! evaluate and report, each one `vpr` command. `predict` keeps its JSON in
//! `results/<experiment>/predict.json`; evaluate and report write the rest of that folder.

use anyhow::{Context as _, Result};

use super::{Context, is_fresh};
use crate::cmd;
use crate::util::write_atomic;

/// A `vpr` subcommand (words separated by spaces) on this experiment, with VPR-Bench's folder for imported techniques.
fn experiment_command(ctx: &Context, subcommand: &str) -> std::process::Command {
    let mut command = ctx.vpr();
    command
        .args(subcommand.split(' '))
        .args(["--experiment", &ctx.experiment]);
    if let Some(dir) = &ctx.bench_dir {
        command.arg("--vpr-bench-dir").arg(dir);
    }
    command
}

/// Stage `check`: `vpr experiment check`, which lists everything the experiment lacks (and
/// stops the run) before any work starts.
pub fn check(ctx: &Context) -> Result<()> {
    cmd::run(&mut experiment_command(ctx, "experiment check"))
}

/// Stage `similarity`: every technique's descriptors and matrices on every dataset.
pub fn similarity(ctx: &Context) -> Result<()> {
    cmd::run(&mut experiment_command(ctx, "experiment similarity"))
}

/// Stage `labels`: similarity matrices of the base and every candidate, and the labels.
pub fn labels(ctx: &Context) -> Result<()> {
    cmd::run(&mut experiment_command(ctx, "labels"))
}

/// Stage `train`: PCA and the MLP.
pub fn train(ctx: &Context) -> Result<()> {
    cmd::run(&mut experiment_command(ctx, "train"))
}

/// Stage `predict`: the chosen technique per query and the Recall@1 table, kept as JSON.
pub fn predict(ctx: &Context) -> Result<()> {
    let output = cmd::output(experiment_command(ctx, "predict").arg("--json"))?;
    let path = ctx.results.join("predict.json");
    std::fs::create_dir_all(&ctx.results)
        .with_context(|| format!("cannot create {}", ctx.results.display()))?;
    write_atomic(&path, &output.stdout)?;
    println!("{}", String::from_utf8_lossy(&output.stdout));
    Ok(())
}

/// Stage `evaluate`: `report.json` from the stored artifacts, and `costs.json`.
pub fn evaluate(ctx: &Context) -> Result<()> {
    cmd::run(
        experiment_command(ctx, "evaluate")
            .arg("--out")
            .arg(&ctx.results),
    )
}

/// Stage `online`: a reference database of the experiment's first unseen dataset (else its
/// last) in `results/<experiment>/db`, then every one of its queries through `vpr localize
/// --compare`: per-query lines in `online.jsonl`, the summary in `online.json`. Skipped when
/// the summary is newer than the database.
pub fn online(ctx: &Context) -> Result<()> {
    let db = ctx.results.join("db");
    cmd::run(experiment_command(ctx, "index build").arg("--out").arg(&db))?;
    let summary = ctx.results.join("online.json");
    if is_fresh(&summary, &db.join("index.json"))? {
        println!("  {} is up to date", summary.display());
        return Ok(());
    }
    let output = cmd::output(
        ctx.vpr()
            .arg("localize")
            .arg("--db")
            .arg(&db)
            .args(["--own-queries", "--compare", "--summary"])
            .arg(&summary),
    )?;
    write_atomic(&ctx.results.join("online.jsonl"), &output.stdout)
}

/// Stage `report`: `report.md`, the CSV tables and the figures.
pub fn report(ctx: &Context) -> Result<()> {
    cmd::run(ctx.vpr().arg("report").arg("--results").arg(&ctx.results))
}
