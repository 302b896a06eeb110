//! `vpr evaluate --experiment --out DIR`: the experiment's report numbers, computed from the
//! stored matrices, labels and predictions, into `DIR/report.json`; the measured compute cost
//! of every strategy into `DIR/costs.json`.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use clap::Args;
use serde::Serialize;
use vpr_data::atomic::write_atomic;
use vpr_eval::cost::strategy_costs;
use vpr_eval::report::{Costs, DatasetCosts, DatasetInfo, Report};

use crate::context::Context;
use crate::experiment::{self, ExperimentArgs};
use crate::{cost, evaluation, pipeline};

/// Arguments of `vpr evaluate`.
#[derive(Debug, Args)]
pub struct EvaluateArgs {
    #[command(flatten)]
    exp: ExperimentArgs,
    /// The results folder (created if needed).
    #[arg(long)]
    out: PathBuf,
}

/// Runs `vpr evaluate`.
pub fn run(ctx: &Context, args: EvaluateArgs) -> Result<()> {
    let exp = args.exp.read(ctx)?;
    let bench = &args.exp.vpr_bench_dir(ctx);
    let data = experiment::load(ctx, &exp, bench)?;
    let model = evaluation::model(ctx, &exp, &data, &args.exp.experiment)?;
    let chosen = evaluation::load_predictions(ctx, &exp, &model, &data, &args.exp.experiment)?;
    let table = evaluation::table(ctx, &exp, &data, &chosen, bench)?;
    let candidates = evaluation::candidate_names(&exp);

    let mut techniques = vec![&exp.base];
    techniques.extend(&exp.candidates);
    let built = techniques
        .iter()
        .map(|t| {
            pipeline::build(
                ctx,
                t,
                &toml::Table::new(),
                &pipeline::Training::Experiment(&exp),
            )
        })
        .collect::<Result<Vec<_>>>()?;
    let position = |name: &str| candidates.iter().position(|c| c == name).unwrap_or(0);
    let average = position(&table.best_average_pair);
    let costs = Costs {
        datasets: data
            .iter()
            .zip(&table.rows)
            .zip(&table.traces)
            .map(|((d, row), trace)| {
                let measured = techniques
                    .iter()
                    .zip(&built)
                    .map(|(t, b)| cost::technique(ctx, &d.sd, &t.name, b, bench))
                    .collect::<Result<Vec<_>>>()?;
                let classifier_ms = cost::classifier(&model.classifier, d)?;
                let specific = position(row.dataset_pair.as_deref().unwrap_or_default());
                Ok(DatasetCosts {
                    dataset: d.name.clone(),
                    strategies: strategy_costs(
                        &measured[0],
                        &measured[1..],
                        classifier_ms,
                        average,
                        specific,
                        &trace.chosen_share,
                    ),
                    techniques: measured,
                    classifier_ms,
                })
            })
            .collect::<Result<_>>()?,
    };

    let report = Report {
        experiment: exp.params.name.clone(),
        description: exp.params.description.clone(),
        base: exp.base.name.clone(),
        features: exp.features.name.clone(),
        candidates,
        datasets: data
            .iter()
            .map(|d| DatasetInfo {
                name: d.name.clone(),
                role: d.role,
                n_queries: d.sd.ds.n_queries(),
                n_refs: d.sd.ds.n_refs(),
                table_one: d.labels.table_one(&d.splits),
            })
            .collect(),
        table_two: table,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    write_json(ctx, &args.out.join("report.json"), &report)?;
    write_json(ctx, &args.out.join("costs.json"), &costs)?;
    Ok(())
}

/// Writes `value` as pretty JSON with a final newline, atomically.
pub fn write_json(ctx: &Context, path: &Path, value: &impl Serialize) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value)?;
    bytes.push(b'\n');
    write_atomic(path, |w| w.write_all(&bytes))?;
    ctx.say(format!("wrote {}", path.display()));
    Ok(())
}
