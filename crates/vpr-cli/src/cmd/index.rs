//! `vpr index build`: the reference database of the online path — every technique's reference
//! descriptors of one dataset and the experiment's trained model, in one folder; `vpr index
//! ann`: an approximate index (usearch's HNSW) of a database's base references, from which
//! `vpr localize --fusion shortlist:K --ann FILE` takes each query's shortlist; `vpr index
//! merge`: the shards of `vpr describe` joined into one matrix.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use vpr_pipeline::ExperimentRun;

use crate::context::Context;
use crate::experiment::ExperimentArgs;

/// `vpr index …`.
#[derive(Debug, Subcommand)]
pub enum IndexCommand {
    /// Build a reference database for `vpr localize`.
    Build(BuildArgs),
    /// Join the shards `vpr describe --shard i/n` wrote into one descriptor matrix, after
    /// checking that every shard is there and that all were made by one technique (fingerprint
    /// and learned state's checksums) on one side of one dataset.
    Merge(MergeArgs),
    /// Build an HNSW index (usearch) of a database's base references, for `vpr localize
    /// --fusion shortlist:K --ann FILE`; it carries the base's fingerprint.
    Ann(AnnArgs),
}

/// Arguments of `vpr index ann`.
#[derive(Debug, Args)]
pub struct AnnArgs {
    /// The database (`vpr index build --out`).
    #[arg(long)]
    db: PathBuf,
    /// The index file to write (usearch's format), with its record beside it as `FILE.json`.
    #[arg(long)]
    out: PathBuf,
    /// How descriptors are compared while searching (the shortlist is then scored again by
    /// the base's own similarity): `cosine` or `dot`.
    #[arg(long, default_value = "cosine")]
    metric: vpr_index::Metric,
    /// How each vector is stored: `f32`, `f16` or `i8` (cosine only).
    #[arg(long, default_value = "f32")]
    storage: vpr_index::Quantization,
    /// Edges per node of the graph.
    #[arg(long, default_value_t = 16)]
    connectivity: usize,
    /// Candidates kept while inserting.
    #[arg(long, default_value_t = 128)]
    expansion_add: usize,
    /// Candidates kept while searching (at least the shortlist's K is searched). The defaults
    /// recalled 0.986 of the exact top 10 at a million synthetic references, 0.672 where the
    /// queries lie far from every reference (docs/benchmarks.md).
    #[arg(long, default_value_t = 512)]
    expansion_search: usize,
}

/// Arguments of `vpr index merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The shards folder (`vpr describe --out`).
    dir: PathBuf,
    /// The matrix to write (.npy, f32), with its record beside it as `FILE.json` appended.
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `vpr index build`.
#[derive(Debug, Args)]
pub struct BuildArgs {
    #[command(flatten)]
    exp: ExperimentArgs,
    /// The reference dataset (a name in datasets.toml); by default the experiment's first
    /// unseen dataset, else its last one.
    #[arg(long)]
    dataset: Option<String>,
    /// The database folder to write.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `vpr index …`.
pub fn run(ctx: &Context, command: IndexCommand) -> Result<()> {
    match command {
        IndexCommand::Build(args) => build(ctx, args),
        IndexCommand::Merge(args) => merge(ctx, args),
        IndexCommand::Ann(args) => ann(ctx, args),
    }
}

#[cfg(feature = "usearch")]
fn ann(ctx: &Context, args: AnnArgs) -> Result<()> {
    use vpr_index::usearch::{UsearchIndex, UsearchParams, record_path};
    let db = vpr_localize::Database::open(&args.db)?;
    let base = &db.index.base;
    let (Some(refs), Some(record)) = (db.refs(base), db.record(base)) else {
        anyhow::bail!(
            "database {}: no references of its base `{base}`",
            args.db.display()
        );
    };
    let record_out = record_path(&args.out);
    // Nothing of the database's folder may be replaced.
    let inputs: Vec<PathBuf> = std::fs::read_dir(&args.db)
        .map(|entries| entries.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    for out in [&args.out, &record_out] {
        super::refuse_input_as_output(out, inputs.iter().map(PathBuf::as_path))?;
    }
    let params = UsearchParams {
        metric: args.metric,
        quantization: args.storage,
        connectivity: args.connectivity,
        expansion_add: args.expansion_add,
        expansion_search: args.expansion_search,
    };
    let index = UsearchIndex::build(refs, params, vpr_localize::index_fingerprint(record))?;
    index.save(&args.out)?;
    ctx.say(format!(
        "index {}: {} references of {} ({} values, {:?}), record {}",
        args.out.display(),
        refs.nrows(),
        base,
        refs.ncols(),
        params.quantization,
        record_out.display()
    ));
    Ok(())
}

#[cfg(not(feature = "usearch"))]
fn ann(_: &Context, _: AnnArgs) -> Result<()> {
    anyhow::bail!("this vpr was built without feature `usearch`: `vpr index ann` needs it")
}

fn merge(ctx: &Context, args: MergeArgs) -> Result<()> {
    let record = vpr_pipeline::shard::merged_record_path(&args.out);
    // Neither the matrix nor its record may be one of the shards' files being read.
    let shards: Vec<PathBuf> = std::fs::read_dir(&args.dir)
        .map(|entries| entries.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    for out in [&args.out, &record] {
        super::refuse_input_as_output(out, shards.iter().map(PathBuf::as_path))?;
    }
    let merged = vpr_pipeline::shard::merge_shards(&args.dir, &args.out)?;
    ctx.say(format!(
        "merged {} shard{}: {}x{} {} descriptors of {} {}, wrote {} and {}",
        merged.shard[1],
        if merged.shard[1] == 1 { "" } else { "s" },
        merged.n_images,
        merged.dim,
        merged.technique,
        merged.dataset,
        merged.side.images(),
        args.out.display(),
        record.display()
    ));
    Ok(())
}

fn build(ctx: &Context, args: BuildArgs) -> Result<()> {
    let pipeline = args.exp.pipeline(ctx);
    let run = ExperimentRun::open(&pipeline, args.exp.read(ctx)?)?;
    let data = run.load()?;
    let model = run.model(&args.exp.experiment)?;
    let entry = match &args.dataset {
        Some(name) => ctx.manifests()?.dataset(name)?.clone(),
        None => run.default_database_dataset()?.clone(),
    };
    let index = run.write_database(&data, &model, &entry, &args.out)?;
    println!(
        "database {}: {} references of {} for {} techniques (base {}, static pair {})",
        args.out.display(),
        index.n_refs,
        index.dataset,
        index.techniques.len(),
        index.base,
        index.static_pair
    );
    Ok(())
}
