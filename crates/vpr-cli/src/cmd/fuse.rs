//! `vpr fuse`: multi-process fusion of similarity matrices, streamed from disk in blocks of
//! queries so that no matrix is ever wholly in memory.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use ndarray::{Array2, Axis};
use vpr_data::npy::{MatrixReader, f32_matrix_header, write_array};
use vpr_data::{DataError, atomic::write_atomic};
use vpr_fusion::{FusionError, RowSource, fuse_streamed, top_k};

use crate::context::Context;

/// Arguments of `vpr fuse`.
#[derive(Debug, Args)]
pub struct FuseArgs {
    /// Query×reference similarity matrices (.npy, f32 or f64), two or more.
    #[arg(long = "similarity", required = true)]
    similarities: Vec<PathBuf>,
    /// Where to write the fused Q×R f32 matrix or, with `--top-k`, the Q×K int64 matrix of each
    /// query's best references, best first.
    #[arg(long)]
    out: PathBuf,
    /// Keep only each query's K best references (one matrix is then enough: its own ranking).
    #[arg(long)]
    top_k: Option<usize>,
    /// With `--top-k`, also write the pairs as hloc's `pairs-*.txt` (`QUERY REF` per line,
    /// images named relative to `--dataset`'s folder, each query's best first).
    #[arg(long, requires_all = ["top_k", "dataset"])]
    pairs: Option<PathBuf>,
    /// The dataset the matrices belong to (their shapes are checked against it), which names
    /// the images of `--pairs`.
    #[arg(long)]
    dataset: Option<PathBuf>,
    #[command(flatten)]
    gaps: super::GapsArg,
    /// Queries fused at a time.
    #[arg(long, default_value_t = 512)]
    block: usize,
    /// `mpf` (over every reference), or `shortlist:K`: MPF over the first matrix's K best
    /// references of each query, the others scoring only those and an even sample of 64 (which
    /// normalises them); references outside score -1 in the fused matrix. Says how many
    /// queries' top-1 a certificate proves is exact MPF's (each other matrix bounded by its own
    /// range) and how many top-1s differ from exact MPF's.
    #[arg(long, default_value = "mpf", conflicts_with = "top_k")]
    fusion: vpr_fusion::shortlist::Fusion,
}

/// A `.npy` file as a fusion row source.
struct NpySource(MatrixReader);

/// Either a read error or a fusion error, naming the file.
#[derive(Debug, thiserror::Error)]
enum SourceError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Fusion(#[from] FusionError),
}

impl RowSource for NpySource {
    type Error = SourceError;
    fn n_rows(&self) -> usize {
        self.0.rows()
    }
    fn n_cols(&self) -> usize {
        self.0.cols()
    }
    fn read_rows(&mut self, start: usize, len: usize) -> Result<Array2<f32>, SourceError> {
        Ok(self.0.read_rows(start, len)?)
    }
}

/// Runs `vpr fuse`.
pub fn run(ctx: &Context, args: FuseArgs) -> Result<()> {
    if args.similarities.len() < 2 && args.top_k.is_none() {
        bail!("fusion needs at least two --similarity matrices (or --top-k to rank one)");
    }
    let inputs = || args.similarities.iter().map(|p| p.as_path());
    super::refuse_input_as_output(&args.out, inputs())?;
    if let Some(pairs) = &args.pairs {
        super::refuse_input_as_output(pairs, inputs())?;
        if *pairs == args.out {
            bail!("{}: given as both --out and --pairs", pairs.display());
        }
    }
    if args.top_k == Some(0) {
        bail!("--top-k must be at least 1");
    }
    let mut sources = args
        .similarities
        .iter()
        .map(|p| Ok(NpySource(MatrixReader::open(p)?)))
        .collect::<Result<Vec<_>>>()?;
    let (rows, cols) = (sources[0].n_rows(), sources[0].n_cols());
    let dataset = args
        .dataset
        .as_deref()
        .map(|d| vpr_data::Dataset::open_with(d, args.gaps.gaps()))
        .transpose()?;
    if let Some(ds) = &dataset {
        for (path, source) in args.similarities.iter().zip(&sources) {
            ds.check_matrix(path, source.n_rows(), source.n_cols())?;
        }
    }
    let name = |e: SourceError| named(&args.similarities, e);
    match args.top_k {
        Some(k) => {
            let best = if let [only] = sources.as_mut_slice() {
                rank_one(only, &args, k.min(cols))
            } else {
                fused_top_k(&mut sources, &args, k.min(cols))
            }
            .map_err(name)?;
            // The pairs first: their names are checked there, before any output exists.
            if let (Some(path), Some(ds)) = (&args.pairs, &dataset) {
                write_pairs(path, ds, &best)?;
                ctx.say(format!("wrote {} pairs to {}", best.len(), path.display()));
            }
            write_array(&args.out, &best)?;
        }
        None if args.fusion != vpr_fusion::shortlist::Fusion::Mpf => {
            let stats = write_shortlist_fused(&mut sources, &args).map_err(|e| match e {
                Failure::Source(e) => name(e),
                Failure::Write(e) => e.into(),
            })?;
            ctx.say(format!("{}: {stats}", args.fusion));
        }
        None => write_fused(&mut sources, &args).map_err(|e| match e {
            Failure::Source(e) => name(e),
            Failure::Write(e) => e.into(),
        })?,
    }
    ctx.say(format!(
        "fused {} matrices of {rows}x{cols} into {}",
        args.similarities.len(),
        args.out.display()
    ));
    Ok(())
}

/// A fusion error with the files it is about named (`paths` in the order fused).
fn named(paths: &[PathBuf], e: SourceError) -> anyhow::Error {
    match e {
        SourceError::Fusion(FusionError::ShapeMismatch {
            technique,
            rows,
            cols,
            expected_rows,
            expected_cols,
        }) => anyhow::anyhow!(
            "{}: {rows}x{cols} matrix, but {} is {expected_rows}x{expected_cols}",
            paths[technique].display(),
            paths[0].display()
        ),
        SourceError::Fusion(FusionError::NonFinite {
            technique,
            query,
            ref_idx,
        }) => anyhow::anyhow!(
            "{}: non-finite value at row {query}, column {ref_idx}",
            paths[technique].display()
        ),
        other => other.into(),
    }
}

/// Writes hloc's pairs: for each query, a line per reference of its row of `best`.
fn write_pairs(path: &std::path::Path, ds: &vpr_data::Dataset, best: &Array2<i64>) -> Result<()> {
    let (queries, refs) = vpr_data::hloc::image_names(ds)?;
    let pairs = best
        .indexed_iter()
        .map(|((q, _), &r)| (queries[q].as_str(), refs[r as usize].as_str()));
    Ok(vpr_data::hloc::write_pairs(path, pairs)?)
}

/// Fuses the sources and returns each query's `k` best references, best first.
fn fused_top_k(
    sources: &mut [NpySource],
    args: &FuseArgs,
    k: usize,
) -> Result<Array2<i64>, SourceError> {
    let mut best = Array2::<i64>::zeros((sources[0].n_rows(), k));
    fuse_streamed(sources, args.block, |start, block| {
        for (q, row) in block.axis_iter(Axis(0)).enumerate() {
            for (j, r) in top_k(row, k).into_iter().enumerate() {
                best[[start + q, j]] = r as i64;
            }
        }
        Ok(())
    })?;
    Ok(best)
}

/// One matrix's own ranking, each query's `k` best references, best first: its raw scores, not
/// min–max normalised ones (normalising could round near scores into ties).
fn rank_one(source: &mut NpySource, args: &FuseArgs, k: usize) -> Result<Array2<i64>, SourceError> {
    let (rows, cols) = (source.n_rows(), source.n_cols());
    let mut best = Array2::<i64>::zeros((rows, k));
    let block = args.block.max(1);
    for start in (0..rows).step_by(block) {
        let len = block.min(rows - start);
        let scores = source.read_rows(start, len)?;
        for (q, row) in scores.axis_iter(Axis(0)).enumerate() {
            if let Some(ref_idx) = row.iter().position(|v| !v.is_finite()) {
                return Err(FusionError::NonFinite {
                    technique: 0,
                    query: start + q,
                    ref_idx,
                }
                .into());
            }
            for (j, r) in top_k(row, k.min(cols)).into_iter().enumerate() {
                best[[start + q, j]] = r as i64;
            }
        }
    }
    Ok(best)
}

/// Why writing the fused matrix failed: a source, or the output itself.
enum Failure {
    Source(SourceError),
    Write(DataError),
}

/// Fuses the sources over each query's shortlist and writes the fused matrix block by block
/// inside one atomic write; the others are bounded by their own ranges, read first.
fn write_shortlist_fused(
    sources: &mut [NpySource],
    args: &FuseArgs,
) -> Result<vpr_fusion::shortlist::ShortlistStats, Failure> {
    use vpr_fusion::shortlist::{Fusion, fuse_shortlist_streamed, source_bounds};
    let Fusion::Shortlist { k } = args.fusion else {
        unreachable!("only a shortlist fusion comes here");
    };
    let ranges = sources[1..]
        .iter_mut()
        .map(|s| source_bounds(s, args.block))
        .collect::<Result<Vec<_>, _>>()
        .map_err(Failure::Source)?;
    write_blocks(sources, args, |sources, emit| {
        fuse_shortlist_streamed(sources, args.block, k, &ranges, |_, block, _| emit(block))
    })
}

/// Fuses the sources and writes the fused matrix block by block inside one atomic write.
fn write_fused(sources: &mut [NpySource], args: &FuseArgs) -> Result<(), Failure> {
    write_blocks(sources, args, |sources, emit| {
        fuse_streamed(sources, args.block, |_, block| emit(block))
    })
}

/// Writes `--out` as an f32 matrix of the sources' shape inside one atomic write, from the
/// blocks `fuse(sources, emit)` hands to `emit` in order; a fusion error abandons the write.
fn write_blocks<T>(
    sources: &mut [NpySource],
    args: &FuseArgs,
    fuse: impl FnOnce(
        &mut [NpySource],
        &mut dyn FnMut(ndarray::ArrayView2<'_, f32>) -> Result<(), SourceError>,
    ) -> Result<T, SourceError>,
) -> Result<T, Failure> {
    let (rows, cols) = (sources[0].n_rows(), sources[0].n_cols());
    let (mut failure, mut done) = (None, None);
    write_atomic(&args.out, |w| {
        w.write_all(&f32_matrix_header(rows, cols))?;
        let mut emit = |block: ndarray::ArrayView2<'_, f32>| -> Result<(), SourceError> {
            for v in block.iter() {
                w.write_all(&v.to_le_bytes())
                    .map_err(|e| DataError::io(&args.out, e))?;
            }
            Ok(())
        };
        match fuse(sources, &mut emit) {
            Ok(value) => {
                done = Some(value);
                Ok(())
            }
            Err(e) => {
                failure = Some(e);
                Err(std::io::Error::other("fusion failed"))
            }
        }
    })
    .map_err(|e| failure.take().map_or(Failure::Write(e), Failure::Source))?;
    done.ok_or_else(|| {
        Failure::Write(DataError::io(
            &args.out,
            std::io::Error::other("nothing fused"),
        ))
    })
}
