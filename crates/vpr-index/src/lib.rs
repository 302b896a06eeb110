//! Reference indexes: each query's K most similar references, from an exact search over every
//! reference ([`ExactIndex`], the default and the reference) or an approximate one (usearch's
//! HNSW, [`usearch::UsearchIndex`] behind the `usearch` feature), behind one trait
//! ([`RefIndex`]). Every index carries the fingerprint of the technique whose descriptors it
//! holds, and [`check_fingerprint`] refuses one built by another.
//!
//! Scores are similarities, higher better; results are best first, ties to the lower reference
//! index, as everywhere in the toolkit.
//!
//! # Example
//!
//! ```
//! use ndarray::array;
//! use vpr_index::{ExactIndex, Metric, RefIndex};
//!
//! let refs = array![[1.0f32, 0.0], [0.0, 1.0], [0.6, 0.8]];
//! let index = ExactIndex::new(refs, Metric::Cosine, serde_json::json!({"kind": "toy"}));
//! let hits = index.search(array![[0.8f32, 0.6]].view(), 2)?;
//! let best: Vec<usize> = hits[0].iter().map(|h| h.ref_idx).collect();
//! assert_eq!(best, vec![2, 0]); // cos 0.96 and 0.8: reference 2 first
//! # Ok::<(), vpr_index::IndexError>(())
//! ```

mod exact;
#[cfg(feature = "usearch")]
pub mod usearch;

use std::path::PathBuf;

use ndarray::ArrayView2;
use serde::{Deserialize, Serialize};
use serde_json::Value;

pub use exact::ExactIndex;

/// What can go wrong with an index.
#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    /// Queries whose length is not the index's.
    #[error("queries of {found} values, but the index holds descriptors of {expected}")]
    Dim {
        /// The queries' length.
        found: usize,
        /// The index's.
        expected: usize,
    },
    /// An index built for another technique (or other parameters, or other learned state).
    #[error("{}: built for another technique: {found} against {expected}", .path.display())]
    Fingerprint {
        /// The index.
        path: PathBuf,
        /// Its fingerprint (compact JSON).
        found: String,
        /// The one expected.
        expected: String,
    },
    /// The index's own library failed.
    #[error("{}: {reason}", .path.display())]
    Backend {
        /// The index file, or the empty path for one in memory.
        path: PathBuf,
        /// The library's message.
        reason: String,
    },
    /// Parameters the backend cannot take.
    #[error("invalid index parameters: {reason}")]
    Params {
        /// What is wrong.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error(transparent)]
    Data(#[from] vpr_data::DataError),
}

/// How descriptors are compared: both give similarities, higher better.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Metric {
    /// The cosine of the angle between two descriptors.
    Cosine,
    /// Their dot product.
    Dot,
}

impl std::str::FromStr for Metric {
    type Err = IndexError;

    /// `cosine` or `dot`.
    fn from_str(text: &str) -> Result<Self, IndexError> {
        match text {
            "cosine" => Ok(Metric::Cosine),
            "dot" => Ok(Metric::Dot),
            _ => Err(IndexError::Params {
                reason: format!("metric `{text}` is neither cosine nor dot"),
            }),
        }
    }
}

/// How each reference vector is stored in an approximate index's graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Quantization {
    /// 4 bytes a value.
    F32,
    /// 2 bytes a value (IEEE half).
    F16,
    /// 1 byte a value: for cosine only (usearch scales unit vectors to ±127).
    I8,
}

impl std::str::FromStr for Quantization {
    type Err = IndexError;

    /// `f32`, `f16` or `i8`.
    fn from_str(text: &str) -> Result<Self, IndexError> {
        match text {
            "f32" => Ok(Quantization::F32),
            "f16" => Ok(Quantization::F16),
            "i8" => Ok(Quantization::I8),
            _ => Err(IndexError::Params {
                reason: format!("storage `{text}` is none of f32, f16, i8"),
            }),
        }
    }
}

/// One reference found for a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// The reference's index.
    pub ref_idx: usize,
    /// Its similarity to the query (the backend's: an approximate index's may be quantised).
    pub score: f32,
}

/// An index of reference descriptors.
pub trait RefIndex: Send + Sync {
    /// How many references it holds.
    fn n_refs(&self) -> usize;
    /// Their descriptors' length.
    fn dim(&self) -> usize;
    /// The fingerprint of the technique whose descriptors it holds.
    fn fingerprint(&self) -> &Value;
    /// Whether [`search`](Self::search) returns exactly each query's `k` best references (with
    /// exact scores); an approximate index returns close to them.
    fn is_exact(&self) -> bool;
    /// Each query's `k` most similar references (fewer when there are fewer), best first,
    /// ties to the lower index.
    fn search(&self, queries: ArrayView2<'_, f32>, k: usize) -> Result<Vec<Vec<Hit>>, IndexError>;
}

/// Where the record of index file `path` lives: `path` with `.json` appended.
pub fn record_path(path: &std::path::Path) -> PathBuf {
    vpr_data::atomic::beside(path, ".json")
}

/// Refuses `index` (read from `path`) unless it was built for the technique of fingerprint
/// `expected`.
pub fn check_fingerprint(
    index: &dyn RefIndex,
    expected: &Value,
    path: &std::path::Path,
) -> Result<(), IndexError> {
    if index.fingerprint() == expected {
        return Ok(());
    }
    Err(IndexError::Fingerprint {
        path: path.to_owned(),
        found: index.fingerprint().to_string(),
        expected: expected.to_string(),
    })
}

/// Scores each query's `candidates` (an approximate index's hits, say) again, exactly, from
/// the references' own descriptors `refs` by `metric`, best first, ties to the lower index:
/// an approximate shortlist with exact scores, whose order within it is then the exact
/// search's.
pub fn rescore(
    queries: ArrayView2<'_, f32>,
    candidates: &[Vec<Hit>],
    refs: ArrayView2<'_, f32>,
    metric: Metric,
) -> Result<Vec<Vec<Hit>>, IndexError> {
    check_dim(queries, refs.ncols())?;
    let norm = |v: ndarray::ArrayView1<'_, f32>| v.dot(&v).sqrt();
    Ok(candidates
        .iter()
        .enumerate()
        .map(|(q, hits)| {
            let query = queries.row(q);
            let mut out: Vec<Hit> = hits
                .iter()
                .filter(|h| h.ref_idx < refs.nrows())
                .map(|h| {
                    let r = refs.row(h.ref_idx);
                    let dot = query.dot(&r);
                    let score = match metric {
                        Metric::Dot => dot,
                        Metric::Cosine => {
                            let n = norm(query) * norm(r);
                            if n > 0.0 { dot / n } else { 0.0 }
                        }
                    };
                    Hit {
                        ref_idx: h.ref_idx,
                        score,
                    }
                })
                .collect();
            sort_hits(&mut out);
            out
        })
        .collect())
}

/// Checks queries' length against an index's.
fn check_dim(queries: ArrayView2<'_, f32>, dim: usize) -> Result<(), IndexError> {
    if queries.ncols() != dim {
        return Err(IndexError::Dim {
            found: queries.ncols(),
            expected: dim,
        });
    }
    Ok(())
}

/// Sorts hits best first, ties to the lower index (`-0.0` equal to `0.0`).
fn sort_hits(hits: &mut [Hit]) {
    hits.sort_unstable_by(|a, b| {
        (b.score + 0.0)
            .total_cmp(&(a.score + 0.0))
            .then(a.ref_idx.cmp(&b.ref_idx))
    });
}
