//! The exact backend: every reference scored for every query, a block of queries at a time, and
//! each row's best `k` selected; the reference the approximate backends are measured against.

use ndarray::{Array2, ArrayView2, Axis};
use rayon::prelude::*;
use serde_json::Value;

use crate::{Hit, IndexError, Metric, RefIndex, check_dim, sort_hits};

/// Scores a block of queries against every reference: `scores[q][r]`, higher better.
pub type Scorer = dyn Fn(ArrayView2<'_, f32>, ArrayView2<'_, f32>) -> Result<Array2<f32>, IndexError>
    + Send
    + Sync;

/// Queries scored at a time: bounds the block of scores in memory to this many rows.
const QUERY_BLOCK: usize = 256;

/// Exact search: each query's scores against every reference, by the metric's product (one
/// blocked GEMM per block of queries) or by a technique's own similarity ([`ExactIndex::with_scorer`]).
pub struct ExactIndex {
    refs: Array2<f32>,
    fingerprint: Value,
    scorer: Box<Scorer>,
}

impl ExactIndex {
    /// An exact index of `refs` (one row per reference) compared by `metric`, for the technique
    /// of `fingerprint`.
    pub fn new(refs: Array2<f32>, metric: Metric, fingerprint: Value) -> Self {
        let scorer: Box<Scorer> = match metric {
            Metric::Dot => Box::new(|q, r| Ok(q.dot(&r.t()))),
            Metric::Cosine => Box::new(|q, r| Ok(cosine(q, r))),
        };
        ExactIndex {
            refs,
            fingerprint,
            scorer,
        }
    }

    /// An exact index scoring with `scorer` (a technique's own similarity, so that the scores
    /// are the bits its similarity matrices hold).
    pub fn with_scorer(refs: Array2<f32>, fingerprint: Value, scorer: Box<Scorer>) -> Self {
        ExactIndex {
            refs,
            fingerprint,
            scorer,
        }
    }

    /// The reference descriptors.
    pub fn refs(&self) -> ArrayView2<'_, f32> {
        self.refs.view()
    }

    /// Each query's whole row of scores, a block at a time, handed to `row(q, scores)`: what the
    /// exact search sees, for callers that need more than the best `k` (a row's range).
    pub fn for_each_row(
        &self,
        queries: ArrayView2<'_, f32>,
        mut row: impl FnMut(usize, ndarray::ArrayView1<'_, f32>),
    ) -> Result<(), IndexError> {
        check_dim(queries, self.dim())?;
        for start in (0..queries.nrows()).step_by(QUERY_BLOCK) {
            let end = (start + QUERY_BLOCK).min(queries.nrows());
            let scores =
                (self.scorer)(queries.slice(ndarray::s![start..end, ..]), self.refs.view())?;
            for (i, r) in scores.axis_iter(Axis(0)).enumerate() {
                row(start + i, r);
            }
        }
        Ok(())
    }
}

/// Cosine similarity of rows (a zero row scores 0 with everything).
fn cosine(q: ArrayView2<'_, f32>, r: ArrayView2<'_, f32>) -> Array2<f32> {
    let inv = |m: ArrayView2<'_, f32>| {
        m.map_axis(Axis(1), |v| {
            let n = v.dot(&v).sqrt();
            if n > 0.0 { 1.0 / n } else { 0.0 }
        })
    };
    let mut s = q.dot(&r.t());
    let (iq, ir) = (inv(q), inv(r));
    for (mut row, &a) in s.outer_iter_mut().zip(&iq) {
        row.zip_mut_with(&ir, |v, &b| *v *= a * b);
    }
    s
}

/// The best `k` of one row of scores, best first, ties to the lower index. (`vpr_fusion::top_k`
/// ranks the same way; this crate sits below fusion, so it selects on its own.)
pub(crate) fn best_of_row(scores: ndarray::ArrayView1<'_, f32>, k: usize) -> Vec<Hit> {
    let mut hits: Vec<Hit> = scores
        .iter()
        .enumerate()
        .map(|(ref_idx, &score)| Hit { ref_idx, score })
        .collect();
    let k = k.min(hits.len());
    let cmp = |a: &Hit, b: &Hit| {
        (b.score + 0.0)
            .total_cmp(&(a.score + 0.0))
            .then(a.ref_idx.cmp(&b.ref_idx))
    };
    if k > 0 && k < hits.len() {
        hits.select_nth_unstable_by(k - 1, cmp);
    }
    hits.truncate(k);
    sort_hits(&mut hits);
    hits
}

impl RefIndex for ExactIndex {
    fn n_refs(&self) -> usize {
        self.refs.nrows()
    }

    fn dim(&self) -> usize {
        self.refs.ncols()
    }

    fn fingerprint(&self) -> &Value {
        &self.fingerprint
    }

    fn is_exact(&self) -> bool {
        true
    }

    fn search(&self, queries: ArrayView2<'_, f32>, k: usize) -> Result<Vec<Vec<Hit>>, IndexError> {
        check_dim(queries, self.dim())?;
        let mut out = Vec::with_capacity(queries.nrows());
        for start in (0..queries.nrows()).step_by(QUERY_BLOCK) {
            let end = (start + QUERY_BLOCK).min(queries.nrows());
            let scores =
                (self.scorer)(queries.slice(ndarray::s![start..end, ..]), self.refs.view())?;
            let rows: Vec<Vec<Hit>> = scores
                .axis_iter(Axis(0))
                .into_par_iter()
                .map(|r| best_of_row(r, k))
                .collect();
            out.extend(rows);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;
    use proptest::prelude::*;

    proptest! {
        /// The exact search's best `k` are a stable sort of the whole row's, prefix for prefix.
        #[test]
        fn exact_hits_are_the_rows_stable_order(
            values in proptest::collection::vec(prop_oneof![-2.0f32..2.0, Just(0.5f32)], 24),
            k in 0usize..10,
        ) {
            let refs = Array2::from_shape_vec((6, 4), values[..24].to_vec()).unwrap();
            let queries = refs.slice(ndarray::s![..3, ..]).to_owned();
            let index = ExactIndex::new(refs.clone(), Metric::Dot, Value::Null);
            let hits = index.search(queries.view(), k).unwrap();
            let scores = queries.dot(&refs.t());
            for (q, row) in hits.iter().enumerate() {
                let mut order: Vec<usize> = (0..6).collect();
                order.sort_by(|&a, &b| (scores[[q, b]] + 0.0).total_cmp(&(scores[[q, a]] + 0.0)));
                let expected: Vec<usize> = order.into_iter().take(k).collect();
                let got: Vec<usize> = row.iter().map(|h| h.ref_idx).collect();
                prop_assert_eq!(got, expected);
            }
        }
    }

    #[test]
    fn wrong_lengths_and_fingerprints_are_refused() {
        let index = ExactIndex::new(
            Array2::zeros((2, 3)),
            Metric::Cosine,
            serde_json::json!({"a": 1}),
        );
        let err = index.search(Array2::zeros((1, 4)).view(), 1).unwrap_err();
        assert_eq!(
            err.to_string(),
            "queries of 4 values, but the index holds descriptors of 3"
        );
        let err =
            crate::check_fingerprint(&index, &serde_json::json!({"a": 2}), "db/index".as_ref())
                .unwrap_err();
        assert_eq!(
            err.to_string(),
            "db/index: built for another technique: {\"a\":1} against {\"a\":2}"
        );
        // A zero query has no direction: cosine 0 with everything, never NaN.
        let hits = index.search(Array2::zeros((1, 3)).view(), 2).unwrap();
        assert!(hits[0].iter().all(|h| h.score == 0.0));
    }
}
