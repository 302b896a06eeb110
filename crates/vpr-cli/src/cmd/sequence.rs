//! `vpr sequence`: sequence matching (SeqSLAM, or multi-process fusion's HMM offline or
//! online) over one similarity matrix or several fused, and the Recall@1/5/10 of its matches
//! beside the single-frame ones.

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use clap::{Args, ValueEnum};
use serde::Serialize;
use vpr_data::Dataset;
use vpr_eval::RecallSummary;
use vpr_sequence::{Matches, SequenceParams};

use crate::context::Context;

/// The sequence method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// SeqSLAM: contrast-enhanced differences, best straight line at a range of speeds.
    Seqslam,
    /// Multi-process fusion's HMM, Viterbi-decoded over every query.
    Hmm,
    /// The HMM decoded online, each query `lag` queries late.
    HmmOnline,
}

/// Arguments of `vpr sequence`.
#[derive(Debug, Args)]
pub struct SequenceArgs {
    /// The dataset folder whose ground truth scores the matches (its queries in the order they
    /// were taken, as the toolkit orders them).
    #[arg(long)]
    dataset: PathBuf,
    /// A query×reference similarity matrix (.npy); several are fused (min–max normalised sum),
    /// one is min–max normalised.
    #[arg(long = "similarity", required = true)]
    similarities: Vec<PathBuf>,
    /// The sequence method.
    #[arg(long, value_enum)]
    method: Method,
    /// A parameter of the method: `--set frames=21` (SeqSLAM: window, frames, v_min, v_max,
    /// v_step; the HMM: step_min, step_max, lag).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// What `vpr sequence --json` prints.
#[derive(Debug, Serialize)]
struct Output {
    dataset: String,
    method: Method,
    /// The method's parameters, defaults filled in.
    params: serde_json::Value,
    /// Recall of the sequence's matches, ranked by its scores.
    sequence: RecallSummary,
    /// Recall of the same (fused) matrix frame by frame.
    single_frame: RecallSummary,
}

/// Runs `vpr sequence`.
pub fn run(_ctx: &Context, args: SequenceArgs) -> Result<()> {
    let ds = Dataset::open_with(&args.dataset, args.gaps.gaps())?;
    let matrices = super::read_matrices(&ds, &args.similarities)?;
    let views: Vec<_> = matrices.iter().map(|m| m.view()).collect();
    let fused = vpr_fusion::fuse(&views).context("cannot fuse the similarity matrices")?;
    let overrides = super::parse_overrides(&args.sets)?;
    let (matches, params) = run_method(args.method, overrides, fused.view())?;
    let out = Output {
        dataset: ds.name().to_owned(),
        method: args.method,
        params,
        sequence: vpr_eval::summary(matches.scores.view(), ds.ground_truth())?,
        single_frame: vpr_eval::summary(fused.view(), ds.ground_truth())?,
    };
    if args.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        let (s, f) = (&out.sequence, &out.single_frame);
        println!(
            "{}: {} Recall@1 {:.4} (single frame {:.4}), Recall@5 {:.4} ({:.4}), Recall@10 {:.4} ({:.4}) over {} queries",
            out.dataset,
            serde_json::to_value(out.method)?
                .as_str()
                .unwrap_or_default(),
            s.r1,
            f.r1,
            s.r5,
            f.r5,
            s.r10,
            f.r10,
            s.queries
        );
    }
    Ok(())
}

/// The method's matches over `observations`, and its parameters as used.
fn run_method(
    method: Method,
    mut overrides: toml::Table,
    observations: ndarray::ArrayView2<'_, f32>,
) -> Result<(Matches, serde_json::Value)> {
    if overrides.contains_key("method") {
        anyhow::bail!("--set method=…: the method is --method's");
    }
    let name = serde_json::to_value(method)?;
    let name = name.as_str().unwrap_or_default().to_owned();
    overrides.insert("method".into(), toml::Value::String(name));
    let params: SequenceParams = overrides
        .try_into()
        .map_err(|e: toml::de::Error| anyhow::anyhow!("--set: {}", e.message()))?;
    let matches = params.validate()?.run(observations)?;
    let mut shown = serde_json::to_value(&params)?;
    if let Some(fields) = shown.as_object_mut() {
        fields.remove("method");
    }
    Ok((matches, shown))
}
