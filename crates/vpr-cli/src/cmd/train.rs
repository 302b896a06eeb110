//! `vpr train --experiment`: fit PCA and train the complementarity classifier on an
//! experiment's training split, choosing on its validation split.

use anyhow::{Context as _, Result};
use clap::Args;
use ndarray::{Array2, Axis, concatenate};
use vpr_classifier::features::difference_features;
use vpr_classifier::train::{TrainParams, sweep, train};
use vpr_classifier::{ModelConfig, Pca};

use crate::context::Context;
use crate::experiment::{self, DatasetData, ExperimentArgs};

/// Arguments of `vpr train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    #[command(flatten)]
    exp: ExperimentArgs,
    /// Before training, run a seeded random search of N settings (batch size, learning rate,
    /// hidden width and depth, dropout) and train the one with the lowest validation loss.
    #[arg(long, value_name = "N")]
    sweep: Option<usize>,
    /// Train even when the store holds a model for these exact inputs.
    #[arg(long)]
    force: bool,
}

/// Features and multi-hot targets of the curated queries of one split of every dataset; the
/// reference of each query is its first correct one (what training may know).
fn split_rows(
    pca: &Pca,
    exp: &vpr_data::Experiment,
    data: &[DatasetData],
    range: impl Fn(&DatasetData) -> std::ops::Range<usize>,
) -> Result<(Array2<f32>, Array2<f32>)> {
    let none = exp.params.classifier.none_class;
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for d in data {
        let queries: Vec<usize> = d.labels.curated(range(d), false);
        let pairs: Vec<(usize, usize)> = queries
            .iter()
            .filter_map(|&q| d.sd.ds.ground_truth().correct(q).first().map(|&r| (q, r)))
            .collect();
        xs.push(difference_features(
            pca,
            experiment::difference(exp),
            d.queries.view(),
            d.refs.view(),
            &pairs,
        )?);
        let cols = d.labels.candidates.len() + usize::from(none);
        let n = d.labels.candidates.len();
        // The optional last column is "none": no pair localises the query.
        let y = Array2::from_shape_fn((pairs.len(), cols), |(i, c)| {
            let row = d.labels.pairs.row(pairs[i].0);
            if c < n {
                f32::from(row[c])
            } else {
                f32::from(row.iter().all(|&v| v == 0))
            }
        });
        ys.push(y);
    }
    let stack =
        |m: &[Array2<f32>]| concatenate(Axis(0), &m.iter().map(|a| a.view()).collect::<Vec<_>>());
    Ok((stack(&xs)?, stack(&ys)?))
}

/// Runs `vpr train`.
pub fn run(ctx: &Context, args: TrainArgs) -> Result<()> {
    let exp = args.exp.read(ctx)?;
    let data = experiment::load(ctx, &exp, &args.exp.vpr_bench_dir(ctx))?;
    let key = experiment::model_key(ctx, &exp, &data)?;
    if !args.force && args.sweep.is_none() && ctx.store.load_bytes(&key, "safetensors")?.is_some() {
        println!(
            "model up to date: {} (--force trains again)",
            ctx.store.path(&key, "safetensors").display()
        );
        return Ok(());
    }
    let c = &exp.params.classifier;
    let rows = experiment::pca_rows(&data)?;
    let k = c.pca_dims.min(rows.ncols()).min(rows.nrows());
    let pca = Pca::fit(rows.view(), k, c.seed).context("fitting the PCA")?;
    let (train_x, train_y) = split_rows(&pca, &exp, &data, |d| d.splits.train.clone())?;
    let (val_x, val_y) = split_rows(&pca, &exp, &data, |d| d.splits.val.clone())?;
    let config = ModelConfig {
        base: exp.base.name.clone(),
        candidates: exp.candidates.iter().map(|t| t.name.clone()).collect(),
        none_class: c.none_class,
        hidden: c.hidden.clone(),
        dropout: c.dropout,
        difference: experiment::difference(&exp),
    };
    // The model's shape is whatever the (swept) settings say; train() records it.
    let mut params = TrainParams {
        hidden: c.hidden.clone(),
        dropout: c.dropout,
        learning_rate: c.learning_rate,
        batch_size: c.batch_size,
        max_epochs: c.max_epochs,
        seed: c.seed,
    };
    if let Some(n) = args.sweep {
        let trials = sweep(
            &config,
            &pca,
            &params,
            n,
            c.seed,
            (train_x.view(), train_y.view()),
            (val_x.view(), val_y.view()),
        )?;
        for t in &trials {
            ctx.say(format!(
                "trial: hidden {:?}, dropout {:.3}, learning rate {:.2e}, batch {}: validation loss {:.5} after {} epochs",
                t.params.hidden, t.params.dropout, t.params.learning_rate, t.params.batch_size, t.val_loss, t.epochs
            ));
        }
        if let Some(best) = trials.first() {
            params = best.params.clone();
        }
    }
    let (model, log) = train(
        config,
        pca,
        &params,
        (train_x.view(), train_y.view()),
        (val_x.view(), val_y.view()),
    )?;
    let path = ctx
        .store
        .save_bytes(&key, "safetensors", &model.to_bytes()?)?;
    let log_path = ctx
        .store
        .save_bytes(&key, "log.json", &serde_json::to_vec_pretty(&log)?)?;
    for e in &log.epochs {
        ctx.say(format!(
            "epoch {:>3}: train loss {:.5}, validation loss {:.5}",
            e.epoch, e.train_loss, e.val_loss
        ));
    }
    println!(
        "trained on {} queries (validated on {}), {k} PCA components, stopped after {} epochs by {}; model {}, log {}",
        train_x.nrows(),
        val_x.nrows(),
        log.epochs.len(),
        log.stopped_by,
        path.display(),
        log_path.display()
    );
    Ok(())
}
