//! The `vpr` command line: datasets, imports, fusion and evaluation of place recognition.

mod cmd;
mod context;
mod experiment;
mod progress;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::context::Context;

/// Visual place recognition: the base technique plus its predicted complement.
#[derive(Debug, Parser)]
#[command(name = "vpr", version, about, propagate_version = true)]
struct Cli {
    /// Folder holding the datasets.
    #[arg(long, global = true, env = "VPR_DATA_ROOT", default_value = "data")]
    data_root: PathBuf,
    /// Folder of the manifests (datasets.toml, techniques.toml, experiments/).
    #[arg(long, global = true, env = "VPR_MANIFESTS")]
    manifests: Option<PathBuf>,
    /// Folder of the artifact store (computed matrices, labels, models).
    #[arg(
        long,
        global = true,
        env = "VPR_ARTIFACTS",
        default_value = "artifacts"
    )]
    artifacts: PathBuf,
    /// No progress bars and no summary lines on stderr.
    #[arg(long, short, global = true)]
    quiet: bool,
    /// More log output (repeat for more).
    #[arg(long, short, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check and fetch datasets.
    #[command(subcommand)]
    Data(cmd::data::DataCommand),
    /// Check that an experiment has everything it needs.
    #[command(subcommand)]
    Experiment(cmd::experiment::ExperimentCommand),
    /// Import other tools' outputs.
    #[command(subcommand)]
    Import(cmd::import::ImportCommand),
    /// Recall@1/5/10 of a similarity matrix, or of several fused.
    Recall(cmd::recall::RecallArgs),
    /// A technique's similarity matrix on a dataset.
    Similarity(cmd::similarity::SimilarityArgs),
    /// Fuse similarity matrices by multi-process fusion, streamed in blocks of queries.
    Fuse(cmd::fuse::FuseArgs),
    /// Multi-hot labels of which (base, candidate) fusions localise each query.
    Labels(cmd::labels::LabelsArgs),
    /// Train the complementarity classifier of an experiment.
    #[cfg(feature = "train")]
    Train(cmd::train::TrainArgs),
    /// The technique the classifier chooses per query, and its Recall@1.
    Predict(cmd::predict::PredictArgs),
    /// The report's numbers from the stored artifacts (report.json) and measured costs.
    Evaluate(cmd::evaluate::EvaluateArgs),
    /// Render report.json as report.md, CSV tables and figures.
    Report(cmd::report::ReportArgs),
    /// Reference databases for the online path.
    #[command(subcommand)]
    Index(cmd::index::IndexCommand),
    /// Localise query images against a database: the base, the predicted complement, fused.
    Localize(cmd::localize::LocalizeArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let level = match (cli.quiet, cli.verbose) {
        (true, _) => "error",
        (false, 0) => "warn",
        (false, 1) => "info",
        (false, _) => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();

    let ctx = Context::new(cli.data_root, cli.artifacts, cli.manifests, cli.quiet);
    let result = match cli.command {
        Command::Data(c) => cmd::data::run(&ctx, c),
        Command::Experiment(c) => cmd::experiment::run(&ctx, c),
        Command::Import(c) => cmd::import::run(&ctx, c),
        Command::Recall(a) => cmd::recall::run(&ctx, a),
        Command::Fuse(a) => cmd::fuse::run(&ctx, a),
        Command::Similarity(a) => cmd::similarity::run(&ctx, a),
        Command::Labels(a) => cmd::labels::run(&ctx, a),
        #[cfg(feature = "train")]
        Command::Train(a) => cmd::train::run(&ctx, a),
        Command::Predict(a) => cmd::predict::run(&ctx, a),
        Command::Evaluate(a) => cmd::evaluate::run(&ctx, a),
        Command::Report(a) => cmd::report::run(&ctx, a),
        Command::Index(c) => cmd::index::run(&ctx, c),
        Command::Localize(a) => cmd::localize::run(&ctx, a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
