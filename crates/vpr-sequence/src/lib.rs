//! Sequence matching over similarity matrices: a robot's queries arrive as a stream of frames,
//! and a place seen in one frame is near the place seen in the next. Two methods, both on any
//! queries × references similarity matrix (one technique's, or a fusion's), whole or streamed a
//! block of queries at a time:
//!
//! - [`seqslam`]: SeqSLAM (Milford and Wyeth, ICRA 2012) as OpenSeqSLAM (Sünderhauf, 2013)
//!   computes it: each query's differences contrast-enhanced over a window of references, then
//!   the straight line of lowest summed difference through every reference at a range of
//!   speeds;
//! - [`hmm`]: the hidden Markov model of multi-process fusion (Hausler, Jacobson and Milford,
//!   RA-L 2019): the (fused, normalised) scores as observations, transitions within a window of
//!   reference steps, Viterbi decoding, and an online variant that decides each query a bounded
//!   number of frames late.
//!
//! Both return [`Matches`]: the decoded reference of every query and a score for every
//! reference (higher is better), so that Recall@N ranks references by the sequence evidence.
//!
//! # Example
//!
//! A route traversed twice, the second time with one frame whose best single-frame match is
//! wrong; the sequence puts it back on the route:
//!
//! ```
//! use ndarray::Array2;
//! use vpr_sequence::hmm::HmmParams;
//! use vpr_sequence::seqslam::SeqSlamParams;
//!
//! // Query q matches reference q, except that query 4 looks most like reference 9.
//! let mut s = Array2::from_shape_fn((9, 12), |(q, r)| if q == r { 1.0f32 } else { 0.0 });
//! s[[4, 9]] = 2.0;
//! let hmm = HmmParams::default().validate()?.run(s.view())?;
//! assert_eq!(hmm.matched, (0..9).collect::<Vec<_>>());
//! let seqslam = SeqSlamParams { frames: 5, ..SeqSlamParams::default() }.validate()?;
//! assert_eq!(seqslam.run(s.view())?.matched[4], 4);
//! # Ok::<(), vpr_sequence::SequenceError>(())
//! ```

use ndarray::{Array2, ArrayView1, ArrayView2};
use serde::{Deserialize, Serialize};

pub mod hmm;
pub mod seqslam;

/// What can go wrong while matching sequences.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SequenceError {
    /// A parameter is out of its range.
    #[error("sequence parameter `{field}` {reason}")]
    Param {
        /// The parameter.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A block of queries has another number of references than the blocks before it.
    #[error("a block of queries has {got} references, the blocks before it {expected}")]
    References {
        /// References in the block.
        got: usize,
        /// References in the earlier blocks.
        expected: usize,
    },
    /// Queries came with no reference to match them to.
    #[error("{queries} queries have no reference to match")]
    NoReferences {
        /// Queries in the block.
        queries: usize,
    },
    /// A score is NaN or infinite.
    #[error("query {query} has a non-finite score for reference {ref_idx}")]
    NonFinite {
        /// The query (its row in the whole stream).
        query: usize,
        /// The reference.
        ref_idx: usize,
    },
}

/// The result of a sequence method over a stream of queries.
#[derive(Debug, Clone, PartialEq)]
pub struct Matches {
    /// Per query, the reference the sequence decodes it to.
    pub matched: Vec<usize>,
    /// Per query and reference, the method's score (higher is better; `-inf` where the
    /// method rules a reference out): queries × references, what Recall@N ranks.
    pub scores: Array2<f32>,
}

/// One query's result, as the streamed methods hand them out.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchRow {
    /// The query (its row in the whole stream).
    pub query: usize,
    /// The reference decoded.
    pub matched: usize,
    /// A score for every reference (see [`Matches::scores`]).
    pub scores: Vec<f32>,
}

impl Matches {
    /// Gathers streamed rows, in query order, for `n_refs` references.
    pub fn from_rows(rows: Vec<MatchRow>, n_refs: usize) -> Self {
        let mut scores = Array2::from_elem((rows.len(), n_refs), f32::NEG_INFINITY);
        let mut matched = Vec::with_capacity(rows.len());
        for (i, row) in rows.into_iter().enumerate() {
            debug_assert_eq!(row.query, i, "rows come in query order");
            scores
                .row_mut(i)
                .iter_mut()
                .zip(&row.scores)
                .for_each(|(o, &s)| *o = s);
            matched.push(row.matched);
        }
        Matches { matched, scores }
    }
}

/// A sequence method with its parameters, as manifests and `--set` give them: `method` names
/// it, the other fields are its parameters (defaults filled in).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "kebab-case")]
pub enum SequenceParams {
    /// SeqSLAM.
    Seqslam(seqslam::SeqSlamParams),
    /// The HMM decoded over the whole stream.
    Hmm(hmm::HmmParams),
    /// The HMM decoded online, each query `lag` queries late.
    HmmOnline(hmm::HmmParams),
}

impl SequenceParams {
    /// Checks the method's parameters.
    pub fn validate(&self) -> Result<Sequence, SequenceError> {
        Ok(match self {
            SequenceParams::Seqslam(p) => Sequence::Seqslam(p.validate()?),
            SequenceParams::Hmm(p) => Sequence::Hmm(p.validate()?),
            SequenceParams::HmmOnline(p) => Sequence::HmmOnline(p.validate()?),
        })
    }

    /// The method's name, as `method` gives it.
    pub fn method(&self) -> &'static str {
        match self {
            SequenceParams::Seqslam(_) => "seqslam",
            SequenceParams::Hmm(_) => "hmm",
            SequenceParams::HmmOnline(_) => "hmm-online",
        }
    }
}

/// A sequence method with checked parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum Sequence {
    /// SeqSLAM.
    Seqslam(seqslam::SeqSlam),
    /// The HMM decoded over the whole stream.
    Hmm(hmm::Hmm),
    /// The HMM decoded online.
    HmmOnline(hmm::Hmm),
}

impl Sequence {
    /// The parameters it was made from.
    pub fn params(&self) -> SequenceParams {
        match self {
            Sequence::Seqslam(s) => SequenceParams::Seqslam(s.params().clone()),
            Sequence::Hmm(h) => SequenceParams::Hmm(h.params().clone()),
            Sequence::HmmOnline(h) => SequenceParams::HmmOnline(h.params().clone()),
        }
    }

    /// Matches every query of `scores` (queries × references, in the order they were taken;
    /// for the HMM, min–max normalised observations such as `vpr_fusion::fuse` gives).
    pub fn run(&self, scores: ArrayView2<'_, f32>) -> Result<Matches, SequenceError> {
        match self {
            Sequence::Seqslam(s) => s.run(scores),
            Sequence::Hmm(h) => h.run(scores),
            Sequence::HmmOnline(h) => {
                let mut online = h.online();
                let mut rows = online.push(scores)?;
                rows.extend(online.finish());
                Ok(Matches::from_rows(rows, scores.ncols()))
            }
        }
    }
}

/// The index of the highest value, ties to the lowest index (`0` for an empty row).
pub(crate) fn argmax(values: &[f64]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best
}

/// `row` as f64, or the error naming the first non-finite score.
pub(crate) fn finite_row(
    row: ArrayView1<'_, f32>,
    query: usize,
) -> Result<Vec<f64>, SequenceError> {
    row.iter()
        .enumerate()
        .map(|(ref_idx, &s)| {
            if s.is_finite() {
                Ok(f64::from(s))
            } else {
                Err(SequenceError::NonFinite { query, ref_idx })
            }
        })
        .collect()
}

/// Every row of `block` (queries `first..`) as f64, checked before any is used: a block with a
/// non-finite score changes nothing; so is one of queries without references.
pub(crate) fn finite_block(
    block: ArrayView2<'_, f32>,
    first: usize,
) -> Result<Vec<Vec<f64>>, SequenceError> {
    if block.ncols() == 0 && block.nrows() > 0 {
        return Err(SequenceError::NoReferences {
            queries: block.nrows(),
        });
    }
    block
        .outer_iter()
        .enumerate()
        .map(|(k, row)| finite_row(row, first + k))
        .collect()
}

/// A parameter error.
pub(crate) fn param(field: &'static str, reason: impl Into<String>) -> SequenceError {
    SequenceError::Param {
        field,
        reason: reason.into(),
    }
}

/// Seeded noise for the tests of both methods.
#[cfg(test)]
pub(crate) fn noise(n_queries: usize, n_refs: usize, seed: u64) -> Array2<f32> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    Array2::from_shape_fn((n_queries, n_refs), |_| rng.random::<f32>())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_method_deserialises_from_its_name_and_parameters() {
        let p: SequenceParams =
            serde_json::from_str(r#"{"method": "seqslam", "frames": 21}"#).unwrap();
        let SequenceParams::Seqslam(s) = &p else {
            panic!("{p:?}")
        };
        assert_eq!((s.frames, s.window), (21, 10));
        assert_eq!(p.method(), "seqslam");
        let p: SequenceParams =
            serde_json::from_str(r#"{"method": "hmm-online", "lag": 2}"#).unwrap();
        assert_eq!(
            p,
            SequenceParams::HmmOnline(hmm::HmmParams {
                lag: 2,
                ..Default::default()
            })
        );
        assert_eq!(p.validate().unwrap().params(), p);
        let err =
            serde_json::from_str::<SequenceParams>(r#"{"method": "hmm", "steps": 3}"#).unwrap_err();
        assert!(err.to_string().contains("unknown field `steps`"), "{err}");
        let err = serde_json::from_str::<SequenceParams>(r#"{"method": "dtw"}"#).unwrap_err();
        assert!(err.to_string().contains("unknown variant `dtw`"), "{err}");
    }
}
