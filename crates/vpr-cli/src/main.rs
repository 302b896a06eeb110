//! The `vpr` command line: datasets, imports, fusion and evaluation of place recognition.

mod cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
// The shared parts, under the names the commands use.
use vpr_cli::{GlobalArgs, context, experiment, progress};

/// Visual place recognition: the base technique plus its predicted complement.
#[derive(Debug, Parser)]
#[command(name = "vpr", version, about, propagate_version = true)]
struct Cli {
    #[command(flatten)]
    global: GlobalArgs,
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
    /// Ground truth from positions: UTM coordinates in file names, or CSV positions and frames.
    #[command(subcommand)]
    Gt(cmd::gt::GtCommand),
    /// Write descriptors in other tools' formats.
    #[command(subcommand)]
    Export(cmd::export::ExportCommand),
    /// Import other tools' outputs.
    #[command(subcommand)]
    Import(cmd::import::ImportCommand),
    /// Recall@N, AUC-PR, R@100P and extended precision of a similarity matrix, or of several fused.
    Recall(cmd::recall::RecallArgs),
    /// One side of a dataset described by a technique, whole or one shard of a sharded run.
    Describe(cmd::describe::DescribeArgs),
    /// A technique's similarity matrix on a dataset.
    Similarity(cmd::similarity::SimilarityArgs),
    /// Fuse similarity matrices by multi-process fusion, streamed in blocks of queries.
    Fuse(cmd::fuse::FuseArgs),
    /// Match sequences of queries (SeqSLAM, or multi-process fusion's HMM) over similarity
    /// matrices, and their Recall@1/5/10 beside the single-frame ones.
    Sequence(cmd::sequence::SequenceArgs),
    /// Multi-hot labels of which (base, candidate) fusions localise each query.
    Labels(cmd::labels::LabelsArgs),
    /// Train the complementarity classifier of an experiment (runs `vpr-train`, the one
    /// program that links libtorch; `vpr train --help` shows its options).
    #[command(disable_help_flag = true)]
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
    /// Pictures of results: match galleries, precision-recall curves, similarity heatmaps.
    #[command(subcommand)]
    Viz(cmd::viz::VizCommand),
    /// Localise query images against a database: the base, the predicted complement, fused.
    Localize(cmd::localize::LocalizeArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli.global.init_logging();
    let ctx = cli.global.context();
    let result = match cli.command {
        Command::Data(c) => cmd::data::run(&ctx, c),
        Command::Experiment(c) => cmd::experiment::run(&ctx, c),
        Command::Export(c) => cmd::export::run(&ctx, c),
        Command::Gt(c) => cmd::gt::run(&ctx, c),
        Command::Import(c) => cmd::import::run(&ctx, c),
        Command::Recall(a) => cmd::recall::run(&ctx, a),
        Command::Fuse(a) => cmd::fuse::run(&ctx, a),
        Command::Sequence(a) => cmd::sequence::run(&ctx, a),
        Command::Describe(a) => cmd::describe::run(&ctx, a),
        Command::Similarity(a) => cmd::similarity::run(&ctx, a),
        Command::Labels(a) => cmd::labels::run(&ctx, a),
        Command::Train(a) => cmd::train::run(&cli.global, a),
        Command::Predict(a) => cmd::predict::run(&ctx, a),
        Command::Evaluate(a) => cmd::evaluate::run(&ctx, a),
        Command::Report(a) => cmd::report::run(&ctx, a),
        Command::Index(c) => cmd::index::run(&ctx, c),
        Command::Localize(a) => cmd::localize::run(&ctx, a),
        Command::Viz(c) => cmd::viz::run(&ctx, c),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
