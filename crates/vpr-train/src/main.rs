//! `vpr-train --experiment` (what `vpr train` runs): fit PCA and train the complementarity
//! classifier on an experiment's training split, choosing on its validation split.

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use vpr_cli::GlobalArgs;
use vpr_cli::context::Context;
use vpr_cli::experiment::{ExperimentArgs, SeedsArgs};
use vpr_pipeline::ExperimentRun;

/// Train the complementarity classifier of an experiment.
#[derive(Debug, Parser)]
// The global options come first from `vpr`; those given after `train` override them.
#[command(
    name = "vpr train",
    bin_name = "vpr train",
    version,
    args_override_self = true
)]
struct TrainArgs {
    #[command(flatten)]
    global: GlobalArgs,
    #[command(flatten)]
    exp: ExperimentArgs,
    /// Before training, run a seeded random search of N settings (batch size, learning rate,
    /// hidden width and depth, dropout) and train the one with the lowest validation loss.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=1000))]
    sweep: Option<u16>,
    #[command(flatten)]
    seeds: SeedsArgs,
    /// Train even when the store holds a model for these exact inputs.
    #[arg(long)]
    force: bool,
}

fn main() -> ExitCode {
    let args = TrainArgs::parse();
    args.global.init_logging();
    let ctx = args.global.context();
    match run(&ctx, args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Trains every seed's model the store does not hold for these exact inputs.
fn run(ctx: &Context, args: TrainArgs) -> Result<()> {
    let pipeline = args.exp.pipeline(ctx);
    let run = ExperimentRun::open(&pipeline, args.exp.read(ctx)?)?;
    let n_seeds = usize::from(args.seeds.seeds);
    if !args.force && args.sweep.is_none() {
        let mut stored = Vec::new();
        for seed in run.seeds(n_seeds) {
            stored.push(run.seed_model_is_stored(seed)?);
        }
        if let Some(paths) = stored.into_iter().collect::<Option<Vec<_>>>() {
            println!(
                "model up to date: {} and {} more seeds' (--force trains again)",
                paths[0].display(),
                paths.len() - 1
            );
            return Ok(());
        }
    }
    let data = run.load()?;
    let trained = vpr_train::train_experiment(
        &run,
        &data,
        args.sweep.map(usize::from),
        n_seeds,
        args.force,
    )?;
    for t in &trained.trials {
        ctx.say(format!(
            "trial: hidden {:?}, dropout {:.3}, learning rate {:.2e}, batch {}: validation loss {:.5} after {} epochs",
            t.params.hidden, t.params.dropout, t.params.learning_rate, t.params.batch_size, t.val_loss, t.epochs
        ));
    }
    let deployed = &trained.models[0];
    if let Some(log) = &deployed.log {
        for e in &log.epochs {
            ctx.say(format!(
                "epoch {:>3}: train loss {:.5}, validation loss {:.5}",
                e.epoch, e.train_loss, e.val_loss
            ));
        }
    }
    println!(
        "trained on {} queries (validated on {}), {} PCA components; model {}",
        trained.n_train,
        trained.n_val,
        trained.pca_dims,
        deployed.path.display(),
    );
    for m in &trained.models {
        match &m.log {
            Some(log) => println!(
                "seed {}: stopped after {} epochs by {}",
                m.seed,
                log.epochs.len(),
                log.stopped_by
            ),
            None => println!("seed {}: up to date", m.seed),
        }
    }
    Ok(())
}
