//! `vpr recall`: Recall@N, AUC-PR, recall at 100 % precision and extended precision of one
//! similarity matrix or of several fused by multi-process fusion, against a dataset's ground
//! truth or any ground-truth file, hard and soft.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use clap::Args;
use ndarray::Array2;
use vpr_data::{Dataset, GroundTruth};

use crate::context::Context;

/// Arguments of `vpr recall`.
#[derive(Debug, Args)]
pub struct RecallArgs {
    /// The dataset folder whose ground truth scores the matrix (and whose image counts the
    /// matrix must have).
    #[arg(long, required_unless_present = "ground_truth")]
    dataset: Option<PathBuf>,
    /// A ground-truth file instead of the dataset's: VPR-Bench's pickled `.npy`, the project's
    /// `.csv`, or VPR_Tutorial's `.npz` (`GThard`, and `GTsoft` if it holds one).
    #[arg(long)]
    ground_truth: Option<PathBuf>,
    /// Soft ground truth: references a query may match without penalty (neither a true nor a
    /// false positive); a `.npz` gives its `GTsoft`, a `.npy`/`.csv` its rows.
    #[arg(long)]
    soft_ground_truth: Option<PathBuf>,
    /// A query×reference similarity matrix (.npy); several are fused (min–max normalised sum).
    #[arg(long = "similarity", required = true)]
    similarities: Vec<PathBuf>,
    /// The N of Recall@N, comma-separated.
    #[arg(long = "n", value_delimiter = ',', default_values_t = [1usize, 5, 10])]
    ns: Vec<usize>,
    /// Print one JSON object: `recall@N` for each N, `pr_auc`, `recall@100p`,
    /// `extended_precision` (null when no top-1 retrieval is correct), `queries`,
    /// `queries_with_match`, `soft_only`.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    gaps: super::GapsArg,
}

/// Ground truth and matrices, checked against each other.
struct Inputs {
    name: String,
    hard: GroundTruth,
    soft: Option<GroundTruth>,
    matrices: Vec<Array2<f32>>,
}

/// Runs `vpr recall`.
pub fn run(_ctx: &Context, args: RecallArgs) -> Result<()> {
    let inputs = read_inputs(&args)?;
    let views: Vec<_> = inputs.matrices.iter().map(|m| m.view()).collect();
    let fused;
    let scores = if let [only] = views.as_slice() {
        *only
    } else {
        fused = vpr_fusion::fuse(&views).context("cannot fuse the similarity matrices")?;
        fused.view()
    };
    let metrics =
        vpr_eval::metrics::evaluate(scores, &inputs.hard, inputs.soft.as_ref(), &args.ns)?;
    if args.json {
        println!("{}", serde_json::to_string(&metrics)?);
        return Ok(());
    }
    let recall: Vec<String> = metrics
        .recall
        .iter()
        .map(|(n, r)| format!("Recall@{n} {r:.4}"))
        .collect();
    let pr = metrics.pr.map_or_else(
        || "no correct top-1 retrieval, so no precision-recall figures".to_owned(),
        |p| {
            format!(
                "AUC-PR {:.4}, R@100P {:.4}, EP {:.4}",
                p.auc, p.recall_at_full_precision, p.extended_precision
            )
        },
    );
    let soft = if inputs.soft.is_some() {
        format!(", {} soft-only matches left out", metrics.soft_only)
    } else {
        String::new()
    };
    println!(
        "{}: {}; {} over {} queries ({} with a match{soft})",
        inputs.name,
        recall.join(", "),
        pr,
        metrics.queries,
        metrics.queries_with_match
    );
    Ok(())
}

/// Reads the ground truth and the matrices and checks that they agree in shape.
fn read_inputs(args: &RecallArgs) -> Result<Inputs> {
    let gaps = args.gaps.gaps();
    let dataset = args
        .dataset
        .as_deref()
        .map(|d| Dataset::open_with(d, gaps))
        .transpose()?;
    let matrices = match &dataset {
        Some(ds) => super::read_matrices(ds, &args.similarities)?,
        None => read_same_shape(&args.similarities)?,
    };
    let (n_queries, n_refs) = matrices[0].dim();
    let (hard, mut soft) = match (&args.ground_truth, &dataset) {
        (Some(path), _) => read_ground_truth(path, n_queries, n_refs, gaps)?,
        (None, Some(ds)) => (ds.ground_truth().clone(), None),
        (None, None) => bail!("give --dataset or --ground-truth"),
    };
    if let Some(path) = &args.soft_ground_truth {
        soft = Some(if is_npz(path) {
            vpr_data::npz::read_soft(path, n_refs, n_queries)?
        } else {
            GroundTruth::read(path)?.bind(n_queries, n_refs, gaps)?.0
        });
    }
    let name = dataset.as_ref().map_or_else(
        || hard.path().display().to_string(),
        |ds| ds.name().to_owned(),
    );
    Ok(Inputs {
        name,
        hard,
        soft,
        matrices,
    })
}

/// Whether a path names a `.npz` archive.
fn is_npz(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npz"))
}

/// A ground-truth file fitted to a matrix of `n_queries` × `n_refs` (a `.npz`'s matrices must be
/// its transpose, as VPR_Tutorial's are): its hard rows and, from a `.npz` holding `GTsoft`,
/// its soft rows.
fn read_ground_truth(
    path: &Path,
    n_queries: usize,
    n_refs: usize,
    gaps: vpr_data::Gaps,
) -> Result<(GroundTruth, Option<GroundTruth>)> {
    if !is_npz(path) {
        let (gt, _) = GroundTruth::read(path)?.bind(n_queries, n_refs, gaps)?;
        return Ok((gt, None));
    }
    let read = vpr_data::npz::read_hard_soft(path, n_refs, n_queries)?;
    Ok((read.hard, read.soft))
}

/// The matrices at `paths`, all of the first one's shape.
fn read_same_shape(paths: &[PathBuf]) -> Result<Vec<Array2<f32>>> {
    let matrices: Vec<Array2<f32>> = paths
        .iter()
        .map(|p| vpr_data::npy::read_matrix_f32(p))
        .collect::<Result<_, _>>()?;
    for (m, p) in matrices.iter().zip(paths).skip(1) {
        if m.dim() != matrices[0].dim() {
            bail!(
                "{}: similarity matrix is {:?} but {} is {:?}",
                p.display(),
                m.dim(),
                paths[0].display(),
                matrices[0].dim()
            );
        }
    }
    Ok(matrices)
}
