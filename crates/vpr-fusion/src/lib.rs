//! Multi-process fusion (Hausler et al. 2019): per query, min–max normalise each technique's
//! similarity vector over the references, sum the normalised vectors, take the argmax.
//!
//! A constant vector (max = min) normalises to zeros rather than NaN, so a technique that cannot
//! tell references apart for a query adds nothing to the fused score. NaN or infinite scores are
//! an error naming the technique and the query.
//!
//! # Example
//!
//! Two techniques that each put a wrong reference first for one of two queries put the right
//! one first for both once fused:
//!
//! ```
//! use ndarray::array;
//! use vpr_fusion::{argmax, fused_argmax};
//!
//! // Rows are queries, columns references; query 0 matches reference 0, query 1 reference 2.
//! let a = array![[0.9, 0.1, 0.0], [0.2, 0.3, 0.25]];
//! let b = array![[0.4, 0.5, 0.0], [0.0, 0.1, 1.0]];
//! assert_eq!(argmax(a.row(1)), Some(1)); // a alone is wrong on query 1
//! assert_eq!(argmax(b.row(0)), Some(1)); // b alone is wrong on query 0
//! assert_eq!(fused_argmax(&[a.view(), b.view()])?, vec![0, 2]);
//! # Ok::<(), vpr_fusion::FusionError>(())
//! ```

use ndarray::{Array1, Array2, ArrayView1, ArrayView2, ArrayViewMut1, Axis, Zip};
use rayon::prelude::*;

pub mod shortlist;

/// What can go wrong while fusing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusionError {
    /// No technique to fuse.
    #[error("no technique to fuse")]
    Empty,
    /// A shortlist was asked of matrices without references.
    #[error("no reference to shortlist")]
    NoReferences,
    /// A fusion that is neither `mpf` nor `shortlist:K` with K from 1.
    #[error("fusion `{text}`: expected `mpf` or `shortlist:K` with K a whole number from 1")]
    BadFusion {
        /// The fusion as given.
        text: String,
    },
    /// A shortlist fusion given a number of row ranges other than one per technique but the base.
    #[error("{found} row ranges for {expected} techniques besides the base")]
    RangeCount {
        /// Ranges given.
        found: usize,
        /// Techniques besides the base.
        expected: usize,
    },
    /// Two techniques' matrices have different shapes.
    #[error(
        "technique {technique} has a {rows}x{cols} matrix, but technique 0 has {expected_rows}x{expected_cols}"
    )]
    ShapeMismatch {
        /// Index of the technique in the list.
        technique: usize,
        /// Its rows.
        rows: usize,
        /// Its columns.
        cols: usize,
        /// Rows of the first technique.
        expected_rows: usize,
        /// Columns of the first technique.
        expected_cols: usize,
    },
    /// A score is NaN or infinite.
    #[error("technique {technique} has a non-finite score for query {query} (reference {ref_idx})")]
    NonFinite {
        /// Index of the technique in the list.
        technique: usize,
        /// The query (row).
        query: usize,
        /// The reference (column).
        ref_idx: usize,
    },
}

/// Min–max normalises one similarity vector in place (Eq. 1): `(s − min) / (max − min)`, or all
/// zeros when the vector is constant.
pub fn normalise_in_place(mut scores: ArrayViewMut1<'_, f32>) {
    let (lo, hi) = scores.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &s| {
        (lo.min(s), hi.max(s))
    });
    let range = hi - lo;
    if range > 0.0 && range.is_finite() {
        let inv = 1.0 / range;
        scores.mapv_inplace(|s| (s - lo) * inv);
    } else {
        scores.fill(0.0);
    }
}

/// Checks that every matrix has the first one's shape.
fn check_shapes(matrices: &[ArrayView2<'_, f32>]) -> Result<(usize, usize), FusionError> {
    let first = matrices.first().ok_or(FusionError::Empty)?;
    let (rows, cols) = first.dim();
    for (technique, m) in matrices.iter().enumerate() {
        let (r, c) = m.dim();
        if (r, c) != (rows, cols) {
            return Err(FusionError::ShapeMismatch {
                technique,
                rows: r,
                cols: c,
                expected_rows: rows,
                expected_cols: cols,
            });
        }
    }
    Ok((rows, cols))
}

/// Asks the CPU to start loading the cache line `len` values after `at`: the same column of the
/// next row when rows lie one after another (a standard-layout matrix), which the first pass
/// over a row reaches only after the hardware prefetcher has lost the stream at a page
/// boundary. A hint only: it never faults, whatever the address.
#[inline(always)]
fn prefetch_next_row(at: *const f32, len: usize) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `_mm_prefetch` does not dereference its pointer (a prefetch never faults), and
    // `wrapping_add` computes the address without the in-bounds requirement of `add`.
    #[allow(unsafe_code)]
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(at.wrapping_add(len).cast::<i8>());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (at, len);
}

/// Minimum and maximum of a row, or `None` if it holds a NaN or an infinity. Eight lanes at a
/// time, so the compiler vectorises it; `v * 0.0` is NaN exactly for non-finite `v`.
fn min_max_finite(row: &[f32]) -> Option<(f32, f32)> {
    let mut lo = [f32::INFINITY; 8];
    let mut hi = [f32::NEG_INFINITY; 8];
    let mut poison = [0.0f32; 8];
    let chunks = row.chunks_exact(8);
    let rest = chunks.remainder();
    for (k, c) in chunks.enumerate() {
        if k % 2 == 0 {
            prefetch_next_row(c.as_ptr(), row.len());
        }
        for i in 0..8 {
            lo[i] = lo[i].min(c[i]);
            hi[i] = hi[i].max(c[i]);
            poison[i] += c[i] * 0.0;
        }
    }
    let (mut l, mut h, mut p) = (f32::INFINITY, f32::NEG_INFINITY, 0.0f32);
    for i in 0..8 {
        l = l.min(lo[i]);
        h = h.max(hi[i]);
        p += poison[i];
    }
    for &v in rest {
        l = l.min(v);
        h = h.max(v);
        p += v * 0.0;
    }
    p.is_finite().then_some((l, h))
}

/// Writes the fused scores of one query into `out`: the sum over techniques of each row
/// min–max normalised. Each row is read twice (min/max, then the sum) while it sits in cache,
/// so a whole matrix costs one pass over memory. Errors with the index of the first technique
/// whose row holds a non-finite score.
pub fn fuse_row_into(
    rows: &[ArrayView1<'_, f32>],
    out: ArrayViewMut1<'_, f32>,
) -> Result<(), usize> {
    fuse_row_over_into(rows, &[], out)
}

/// [`fuse_row_into`], but technique `t` is normalised by `over[t]` (a minimum and maximum)
/// where given, rather than by its row's own: the range of a whole row when `rows` hold only
/// some of its references (a shortlist). The arithmetic is [`fuse_row_into`]'s, so equal ranges
/// give equal bits.
pub fn fuse_row_over_into(
    rows: &[ArrayView1<'_, f32>],
    over: &[Option<(f32, f32)>],
    mut out: ArrayViewMut1<'_, f32>,
) -> Result<(), usize> {
    out.fill(0.0);
    for (t, row) in rows.iter().enumerate() {
        let contiguous = row.as_slice().map(std::borrow::Cow::Borrowed);
        let values = contiguous.unwrap_or_else(|| std::borrow::Cow::Owned(row.to_vec()));
        let own = min_max_finite(&values).ok_or(t)?;
        let (lo, hi) = over.get(t).copied().flatten().unwrap_or(own);
        let range = hi - lo;
        if range > 0.0 && range.is_finite() {
            let inv = 1.0 / range;
            Zip::from(&mut out)
                .and(row)
                .for_each(|o, &s| *o += (s - lo) * inv);
        }
    }
    Ok(())
}

impl FusionError {
    /// The error with its query counted from `offset` (a block's first query), where it names one.
    fn at_query_offset(self, offset: usize) -> Self {
        match self {
            FusionError::NonFinite {
                technique,
                query,
                ref_idx,
            } => FusionError::NonFinite {
                technique,
                query: query + offset,
                ref_idx,
            },
            other => other,
        }
    }
}

/// The error for the first non-finite score of `technique`'s row `query`.
fn non_finite(matrices: &[ArrayView2<'_, f32>], technique: usize, query: usize) -> FusionError {
    let ref_idx = matrices[technique]
        .row(query)
        .iter()
        .position(|s| !s.is_finite())
        .unwrap_or(0);
    FusionError::NonFinite {
        technique,
        query,
        ref_idx,
    }
}

/// Fuses techniques' query×reference matrices: the per-query sum of min–max normalised rows
/// (Eq. 2). Every matrix must have the same shape and only finite scores. Queries are fused in
/// parallel.
pub fn fuse(matrices: &[ArrayView2<'_, f32>]) -> Result<Array2<f32>, FusionError> {
    let (rows, cols) = check_shapes(matrices)?;
    let mut fused = Array2::<f32>::zeros((rows, cols));
    let failed = fused
        .axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .filter_map(|(q, out)| {
            let rows: Vec<ArrayView1<'_, f32>> = matrices.iter().map(|m| m.row(q)).collect();
            fuse_row_into(&rows, out).err().map(|t| (q, t))
        })
        .min();
    match failed {
        Some((query, technique)) => Err(non_finite(matrices, technique, query)),
        None => Ok(fused),
    }
}

/// The best reference of every query under the fusion of `matrices`, without materialising
/// the fused matrix: one pass over each matrix, queries in parallel.
pub fn fused_argmax(matrices: &[ArrayView2<'_, f32>]) -> Result<Vec<usize>, FusionError> {
    let (rows, cols) = check_shapes(matrices)?;
    let best: Vec<Result<usize, usize>> = (0..rows)
        .into_par_iter()
        .map_init(
            || Array1::<f32>::zeros(cols),
            |buf, q| {
                let rows: Vec<ArrayView1<'_, f32>> = matrices.iter().map(|m| m.row(q)).collect();
                fuse_row_into(&rows, buf.view_mut())?;
                Ok(argmax(buf.view()).unwrap_or(0))
            },
        )
        .collect();
    best.into_iter()
        .enumerate()
        .map(|(q, b)| b.map_err(|t| non_finite(matrices, t, q)))
        .collect()
}

/// A source of similarity rows that can be read a block of queries at a time, so fusing many
/// large matrices never needs them all in memory.
pub trait RowSource {
    /// The error reading a block can give.
    type Error: From<FusionError>;
    /// Number of queries (rows).
    fn n_rows(&self) -> usize;
    /// Number of references (columns).
    fn n_cols(&self) -> usize;
    /// Rows `start..start + len` as a `len × n_cols` matrix.
    fn read_rows(&mut self, start: usize, len: usize) -> Result<Array2<f32>, Self::Error>;
}

/// An in-memory matrix as a [`RowSource`].
impl RowSource for ArrayView2<'_, f32> {
    type Error = FusionError;
    fn n_rows(&self) -> usize {
        self.nrows()
    }
    fn n_cols(&self) -> usize {
        self.ncols()
    }
    fn read_rows(&mut self, start: usize, len: usize) -> Result<Array2<f32>, FusionError> {
        Ok(self.slice(ndarray::s![start..start + len, ..]).to_owned())
    }
}

/// Per query, the fused ranking's best references.
#[derive(Debug, Clone, PartialEq)]
pub struct TopK {
    /// For each query, up to `k` `(reference, fused score)` pairs, best first.
    pub rows: Vec<Vec<(usize, f32)>>,
}

impl TopK {
    /// The best reference of each query (`None` for a matrix without references).
    pub fn best(&self) -> Vec<Option<usize>> {
        self.rows
            .iter()
            .map(|r| r.first().map(|&(i, _)| i))
            .collect()
    }
}

/// The shape every source shares: that of the first, which the others must have.
fn check_sources<S: RowSource>(sources: &[S]) -> Result<(usize, usize), FusionError> {
    let first = sources.first().ok_or(FusionError::Empty)?;
    let (rows, cols) = (first.n_rows(), first.n_cols());
    for (technique, s) in sources.iter().enumerate() {
        if (s.n_rows(), s.n_cols()) != (rows, cols) {
            return Err(FusionError::ShapeMismatch {
                technique,
                rows: s.n_rows(),
                cols: s.n_cols(),
                expected_rows: rows,
                expected_cols: cols,
            });
        }
    }
    Ok((rows, cols))
}

/// Fuses techniques streamed in blocks of `block_rows` queries, calling `on_block(start, fused)`
/// for each fused block in order. Peak memory is one block per technique plus one fused block.
/// The result equals [`fuse`] of the whole matrices, row for row.
pub fn fuse_streamed<S: RowSource>(
    sources: &mut [S],
    block_rows: usize,
    mut on_block: impl FnMut(usize, ArrayView2<'_, f32>) -> Result<(), S::Error>,
) -> Result<(), S::Error> {
    let (rows, _) = check_sources(sources)?;
    let block_rows = block_rows.max(1);
    let mut start = 0;
    while start < rows {
        let len = block_rows.min(rows - start);
        let blocks = sources
            .iter_mut()
            .map(|s| s.read_rows(start, len))
            .collect::<Result<Vec<_>, _>>()?;
        let views: Vec<_> = blocks.iter().map(|b| b.view()).collect();
        let fused = fuse(&views).map_err(|e| e.at_query_offset(start))?;
        on_block(start, fused.view())?;
        start += len;
    }
    Ok(())
}

/// The top `k` references of every query under the fusion of `sources`, streamed in blocks.
pub fn fuse_top_k<S: RowSource>(
    sources: &mut [S],
    block_rows: usize,
    k: usize,
) -> Result<TopK, S::Error> {
    let mut rows = Vec::new();
    fuse_streamed(sources, block_rows, |_, block| {
        rows.extend(
            block
                .outer_iter()
                .map(|r| top_k(r, k).into_iter().map(|i| (i, r[i])).collect()),
        );
        Ok(())
    })?;
    Ok(TopK { rows })
}

/// The index of the highest score, ties going to the lowest index (a NaN never wins);
/// `None` for an empty vector.
pub fn argmax(scores: ArrayView1<'_, f32>) -> Option<usize> {
    if scores.is_empty() {
        return None;
    }
    let values = scores.as_slice().map_or_else(
        || std::borrow::Cow::Owned(scores.to_vec()),
        std::borrow::Cow::Borrowed,
    );
    // The maximum eight lanes at a time, then the first position holding it: two passes over a
    // row in cache, both vectorised, instead of one branchy pass.
    let mut lanes = [f32::NEG_INFINITY; 8];
    let chunks = values.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..8 {
            lanes[i] = if c[i] > lanes[i] { c[i] } else { lanes[i] };
        }
    }
    let max = rest
        .iter()
        .chain(&lanes)
        .fold(f32::NEG_INFINITY, |m, &v| if v > m { v } else { m });
    Some(values.iter().position(|&v| v == max).unwrap_or(0))
}

/// The indices of the `k` highest scores, best first, ties going to the lower index (`-0.0`
/// ties `0.0`, as in [`argmax`]).
pub fn top_k(scores: ArrayView1<'_, f32>, k: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    let k = k.min(idx.len());
    // `+ 0.0` makes -0.0 equal to 0.0, as `argmax` and every rank in the toolkit treat them.
    let key = |i: usize| scores[i] + 0.0;
    let cmp = |&a: &usize, &b: &usize| key(b).total_cmp(&key(a)).then(a.cmp(&b));
    if k < idx.len() && k > 0 {
        idx.select_nth_unstable_by(k - 1, cmp);
    }
    idx.truncate(k);
    idx.sort_unstable_by(cmp);
    idx
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn normalises_to_unit_range_and_constant_to_zero() {
        let mut v = array![2.0f32, 4.0, 3.0];
        normalise_in_place(v.view_mut());
        assert_eq!(v, array![0.0, 1.0, 0.5]);
        let mut c = array![7.0f32, 7.0];
        normalise_in_place(c.view_mut());
        assert_eq!(c, array![0.0, 0.0]);
    }

    #[test]
    fn fusion_sums_normalised_rows() {
        let a = array![[0.0f32, 10.0, 5.0]];
        let b = array![[1.0f32, 0.0, 3.0]];
        let f = fuse(&[a.view(), b.view()]).unwrap();
        let expected = array![[1.0 / 3.0, 1.0, 0.5 + 1.0]];
        assert!(
            f.iter().zip(&expected).all(|(x, y)| (x - y).abs() < 1e-6),
            "{f}"
        );
        assert_eq!(argmax(f.row(0)), Some(2));
    }

    #[test]
    fn errors_name_the_technique() {
        let a = array![[0.0f32, 1.0]];
        let b = array![[0.0f32, f32::NAN]];
        assert_eq!(
            fuse(&[a.view(), b.view()]).unwrap_err().to_string(),
            "technique 1 has a non-finite score for query 0 (reference 1)"
        );
        let c = array![[0.0f32], [1.0]];
        assert!(matches!(
            fuse(&[a.view(), c.view()]),
            Err(FusionError::ShapeMismatch { technique: 1, .. })
        ));
        assert_eq!(fuse(&[]), Err(FusionError::Empty));
    }

    #[test]
    fn ties_go_to_the_lowest_index() {
        let v = array![1.0f32, 3.0, 3.0, 0.0, 3.0];
        assert_eq!(argmax(v.view()), Some(1));
        assert_eq!(top_k(v.view(), 3), vec![1, 2, 4]);
        assert_eq!(top_k(v.view(), 10), vec![1, 2, 4, 0, 3]);
        assert!(top_k(v.view(), 0).is_empty());
        // Signed zeros tie, as in `argmax`: the lower index first.
        let z = array![-1.0f32, -0.0, 0.0];
        assert_eq!(argmax(z.view()), Some(1));
        assert_eq!(top_k(z.view(), 2), vec![1, 2]);
    }
}
