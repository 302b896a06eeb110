//! `vpr describe`: one side of a dataset described by a technique, whole or as one shard of a
//! sharded run (`--shard i/n`, one scheduler array task each), into a shards folder that
//! `vpr index merge` joins.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, ValueEnum};
use vpr_pipeline::shard::{Shard, ShardJob};
use vpr_pipeline::{Side, Training};

use crate::context::Context;

/// Which images of the dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SideArg {
    /// The query images.
    Query,
    /// The reference images.
    Ref,
}

impl From<SideArg> for Side {
    fn from(side: SideArg) -> Side {
        match side {
            SideArg::Query => Side::Query,
            SideArg::Ref => Side::Ref,
        }
    }
}

/// Arguments of `vpr describe`.
#[derive(Debug, Args)]
pub struct DescribeArgs {
    /// The dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// Which images to describe.
    #[arg(long, value_enum)]
    side: SideArg,
    /// The technique's name in the manifests (`hog`, `densevlad-128`, `resnet-s2`…).
    #[arg(long)]
    technique: String,
    /// Override a parameter of the technique: `--set size=128`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Describe only shard INDEX of COUNT (from 0: contiguous ranges in the dataset's order);
    /// a shard never learns, so a technique that learns is fitted first with `--fit-only`.
    /// Without it the whole side is shard 0/1, in the same layout.
    #[arg(long, value_name = "INDEX/COUNT", default_value = "0/1")]
    shard: Shard,
    /// The shards folder: `shard-IIIII-of-NNNNN.npy` and its `.json` record per shard.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Images described between checkpoints: a killed shard, run again, keeps the parts it
    /// finished.
    #[arg(long, default_value_t = 1024, value_parser = clap::value_parser!(u32).range(1..))]
    part_rows: u32,
    /// Only fit the technique's learned state (vocabulary, whitening) on the dataset's
    /// references into the artifact store, which the shards then share; describe nothing.
    #[arg(long, conflicts_with_all = ["shard", "out"])]
    fit_only: bool,
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// Runs `vpr describe`.
pub fn run(ctx: &Context, args: DescribeArgs) -> Result<()> {
    let manifests = ctx.manifests()?;
    let entry = manifests.technique(&args.technique)?;
    let overrides = super::parse_overrides(&args.sets)?;
    let pipeline = ctx.pipeline(None);
    let sd = pipeline.open_dataset_dir(&args.dataset, args.gaps.gaps())?;
    // The whole side learns what it lacks, as `vpr similarity` does; a shard of several
    // only takes what the fit kept, since shards learning apart could disagree.
    let training = if args.fit_only || args.shard == Shard::WHOLE {
        Training::Dataset(&sd)
    } else {
        Training::KeptOnly(&sd)
    };
    let built = pipeline.build(entry, &overrides, &training)?;
    let Some(out) = args.out else {
        if args.fit_only {
            ctx.say(format!(
                "{}: learned state kept in the artifact store {}, for the shards that use it",
                entry.name,
                pipeline.store().root().display()
            ));
            return Ok(());
        }
        anyhow::bail!("--out DIR is needed (the shards folder), unless --fit-only");
    };
    let side = Side::from(args.side);
    let job = ShardJob {
        side,
        shard: args.shard,
        dir: &out,
        part_rows: args.part_rows as usize,
    };
    let done = pipeline.describe_shard(&sd, &entry.name, &built, &job)?;
    let [start, end] = done.record.rows;
    let images = side.images();
    let what = format!(
        "shard {} of {} {images} of {} (images {start}..{end} of {})",
        args.shard,
        entry.name,
        sd.ds.name(),
        done.record.n_images
    );
    if done.already_done {
        ctx.say(format!(
            "{what}: already described in {}",
            done.path.display()
        ));
    } else if done.resumed_rows > 0 {
        ctx.say(format!(
            "{what}: resumed, {} images kept from an interrupted run, {} described, wrote {}",
            done.resumed_rows,
            done.described_rows,
            done.path.display()
        ));
    } else {
        ctx.say(format!("{what}: wrote {}", done.path.display()));
    }
    Ok(())
}
