//! Shortlist fusion: multi-process fusion over the base technique's K best references only, the
//! other techniques scoring just those (and a sample of the map that normalises them), with a
//! certificate of when a query's top-1 is the one fusion over every reference would give.
//!
//! The shortlist is the base's top K, best first, ties to the lower index ([`crate::top_k`]).
//! Each technique's scores of the shortlisted references are min–max normalised and summed,
//! with [`crate::fuse_row_into`]'s arithmetic: over the technique's whole row where that row's
//! range is known (the exact backend scores every reference for the base, so it knows the
//! base's), otherwise over the shortlist and an even sample of [`RANGE_SAMPLE`] references of
//! the map, which the technique scores besides ([`fuse_shortlist_sampled`]; [`fuse_shortlist`]
//! takes the shortlist alone). A shortlist of every reference so gives the same bits as fusing
//! everything; the best is the highest fused score, ties to the lower reference index. (Normalising the base over the shortlist too would stretch the others' weight: on
//! SPEDTEST with NetVLAD and HOG at K = 100, 34 of 607 top-1s then differ from exact MPF's,
//! against 13 with the base's own range.)
//!
//! # The certificate
//!
//! Fusion over every reference normalises each technique by its row's minimum and maximum over
//! all references, which the shortlist does not see. The certificate is the threshold rule of
//! Fagin, Lotem and Naor ("Optimal aggregation algorithms for middleware", 2003) for one list
//! read in sorted order (the base's, from the index) and the others read only at the references
//! it lists: every reference outside the shortlist has a base score at most the K-th's, and a
//! normalised score of at most 1 under every other technique, so its fused score is at most a
//! threshold; if the shortlist's best beats that threshold, and beats every other shortlisted
//! reference, under every normalisation the references outside could imply, it is the best of
//! all. What is known of each row's range ([`RowRange`]) bounds those normalisations: the exact
//! backend knows the base row's own minimum and maximum; a technique's declared score bounds (a
//! cosine lies in [-1, 1]) bound the others'. Comparisons keep a margin ([`MARGIN`]) for the
//! rounding of the fused sums, so a certified top-1 is exact MPF's also in f32. The rule assumes
//! the shortlist is the base's true top K, which the exact backend guarantees and an approximate
//! index only approaches (its recall@K against exact says how closely).

use ndarray::{ArrayView1, ArrayViewMut1};

use crate::fuse_row_into;

/// References, evenly spaced over the map, whose scores a shortlist fusion adds to the
/// shortlist's to normalise a technique whose row it does not wholly see
/// ([`fuse_shortlist_sampled`]). On SPEDTEST with NetVLAD and K = 100 of 607, normalising the
/// other technique over the shortlist alone changed Recall@1 by up to 0.0115 (CALC); with 64
/// references more, by at most 0.0033.
pub const RANGE_SAMPLE: usize = 64;

/// The [`RANGE_SAMPLE`] references (all, on a map no larger) sampled evenly from `n_refs`:
/// `i · n_refs / RANGE_SAMPLE`, a pure function of the map's size, so runs agree.
pub fn range_sample(n_refs: usize) -> Vec<usize> {
    let n = RANGE_SAMPLE.min(n_refs);
    (0..n).map(|i| i * n_refs / n).collect()
}

/// The least and greatest of `row`'s scores at `refs` and at `sample`: a sampled range.
pub fn sampled_range(row: ArrayView1<'_, f32>, refs: &[usize], sample: &[usize]) -> (f32, f32) {
    refs.iter()
        .chain(sample)
        .map(|&r| row[r])
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), s| {
            (lo.min(s), hi.max(s))
        })
}

/// The margin, per technique fused, by which a certified top-1 must beat every other reference:
/// far above the rounding of a sum of a few normalised f32 scores (each within a few ulps of
/// its real value, an ulp of 1 being 1.2e-7), so that exact MPF computed in f32 ranks it first
/// too.
pub const MARGIN: f32 = 1e-5;

/// What is known, beyond the shortlisted scores, of one technique's scores of a query against
/// every reference: the certificate's only knowledge of the references outside the shortlist.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RowRange {
    /// The row's own minimum and maximum over every reference (the exact backend scores every
    /// reference, so it knows them for the base).
    Exact {
        /// The row's minimum.
        min: f32,
        /// The row's maximum.
        max: f32,
    },
    /// Bounds on every score the technique can give (its metric's, or a map's observed range).
    Bounded {
        /// No score is below this.
        lo: f32,
        /// No score is above this.
        hi: f32,
    },
    /// Nothing: the row's range could be anything that contains the shortlisted scores.
    Unknown,
}

/// One query's fusion over its shortlist.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShortlistBest {
    /// The best reference (an index among all references).
    pub ref_idx: usize,
    /// Its fused score over the shortlist.
    pub score: f32,
    /// Whether it is certified to be exact MPF's top-1 as well.
    pub certified: bool,
}

/// Fuses one query over its shortlist: each technique min–max normalised over its whole row
/// where its range is [`RowRange::Exact`] (the exact backend's base), over the shortlist
/// otherwise, and summed. `refs` are the shortlisted references, base's best first;
/// `rows[t][i]` is technique `t`'s score of `refs[i]` (`t = 0` the base, whose scores are then
/// non-increasing); `ranges[t]` is what is known of technique `t`'s row beyond them; `n_refs`
/// is how many references there are in all. The fused scores go to `fused` (one per
/// shortlisted reference). `exact_top_k` says whether `refs` are the base's true top K (the
/// exact search's; an approximate index's are not, and are never certified). Errors with the
/// index of a technique whose scores hold a NaN or an infinity.
pub fn fuse_shortlist(
    refs: &[usize],
    rows: &[ArrayView1<'_, f32>],
    ranges: &[RowRange],
    n_refs: usize,
    exact_top_k: bool,
    fused: ArrayViewMut1<'_, f32>,
) -> Result<Option<ShortlistBest>, usize> {
    fuse_shortlist_sampled(refs, rows, ranges, &[], n_refs, exact_top_k, fused)
}

/// [`fuse_shortlist`], but a technique whose range is not [`RowRange::Exact`] is normalised by
/// `sampled[t]` where given: the minimum and maximum of its scores over the shortlist and a
/// sample of the other references ([`range_sample`]), closer to its whole row's than the
/// shortlist's alone. The certificate is unchanged: it bounds exact MPF over every row range
/// `ranges` allow, whichever normalisation picked the best.
pub fn fuse_shortlist_sampled(
    refs: &[usize],
    rows: &[ArrayView1<'_, f32>],
    ranges: &[RowRange],
    sampled: &[Option<(f32, f32)>],
    n_refs: usize,
    exact_top_k: bool,
    mut fused: ArrayViewMut1<'_, f32>,
) -> Result<Option<ShortlistBest>, usize> {
    // A shortlist of every reference is the whole row: its own extremes normalise it, as MPF's.
    let sampled = if refs.len() >= n_refs { &[] } else { sampled };
    let over: Vec<Option<(f32, f32)>> = ranges
        .iter()
        .enumerate()
        .map(|(t, r)| match *r {
            RowRange::Exact { min, max } => Some((min, max)),
            RowRange::Bounded { .. } | RowRange::Unknown => sampled.get(t).copied().flatten(),
        })
        .collect();
    crate::fuse_row_over_into(rows, &over, fused.view_mut())?;
    let Some(best) = best_position(refs, fused.view()) else {
        return Ok(None);
    };
    // The rule proves nothing of an approximate shortlist (it may miss a better reference
    // whose base score exceeds the K-th), nor with ranges the shortlisted scores break. It
    // holds whatever the normalisation that picked the best: it bounds exact MPF's over every
    // row range `ranges` allow.
    let certified = exact_top_k
        && ranges_hold(rows, ranges)
        && (refs.len() >= n_refs || certify(refs, rows, ranges, best));
    Ok(Some(ShortlistBest {
        ref_idx: refs[best],
        score: fused[best],
        certified,
    }))
}

/// Whether every shortlisted score lies within what its technique's range says of its row
/// (a cosine rounded just past 1 does not, and would void the bounds).
fn ranges_hold(rows: &[ArrayView1<'_, f32>], ranges: &[RowRange]) -> bool {
    rows.len() == ranges.len()
        && rows.iter().zip(ranges).all(|(row, range)| match *range {
            RowRange::Exact { min: lo, max: hi } | RowRange::Bounded { lo, hi } => {
                row.iter().all(|&s| lo <= s && s <= hi)
            }
            RowRange::Unknown => true,
        })
}

/// The position of the highest fused score, ties to the lower reference index.
fn best_position(refs: &[usize], fused: ArrayView1<'_, f32>) -> Option<usize> {
    (0..refs.len()).reduce(|b, i| {
        let (x, y) = (fused[i] + 0.0, fused[b] + 0.0);
        if x > y || (x == y && refs[i] < refs[b]) {
            i
        } else {
            b
        }
    })
}

/// The interval `[lo, hi]` of technique `t`'s row range (max − min over every reference) given
/// what is known, and the shortlisted scores' own extremes. For the base (`t == 0`) the row's
/// maximum is the shortlist's first score and its minimum at most the last.
fn range_interval(t: usize, row: ArrayView1<'_, f32>, range: RowRange) -> (f32, f32) {
    let (s_min, s_max) = row
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &s| {
            (lo.min(s), hi.max(s))
        });
    match range {
        RowRange::Exact { min, max } => (max - min, max - min),
        RowRange::Bounded { lo, .. } if t == 0 => (s_max - s_min, s_max - lo),
        RowRange::Bounded { lo, hi } => (s_max - s_min, hi - lo),
        RowRange::Unknown => (s_max - s_min, f32::INFINITY),
    }
}

/// The least, over every normalisation the ranges allow, of technique `t`'s normalised score of
/// the shortlist's best minus that of a reference outside it.
fn worst_gain_over_outside(
    t: usize,
    row: ArrayView1<'_, f32>,
    best: usize,
    range: RowRange,
) -> f32 {
    let s_min = row.iter().fold(f32::INFINITY, |lo, &s| lo.min(s));
    let last = row[row.len() - 1];
    let s = row[best];
    if t == 0 {
        // Outside, the base scores at most the shortlist's last; the gain is least when the
        // row's range is widest.
        let (_, widest) = range_interval(0, row, range);
        return if widest.is_finite() && widest > 0.0 {
            (s - last) / widest
        } else {
            0.0
        };
    }
    // Outside, a normalised score is at most 1; the best's own is least when the row's maximum
    // is as high as it can be and its minimum the shortlist's.
    match range {
        RowRange::Exact { min, max } if max > min => (s - min) / (max - min) - 1.0,
        // `hi - s_min` can overflow for bounds near f32's limits; -1 is then the safe bound.
        RowRange::Bounded { hi, .. } if (hi - s_min).is_finite() && hi > s_min => {
            (s - hi) / (hi - s_min)
        }
        _ => -1.0,
    }
}

/// Whether the shortlist's best (at position `best`) is certified to be exact MPF's top-1: see
/// the module's documentation.
fn certify(refs: &[usize], rows: &[ArrayView1<'_, f32>], ranges: &[RowRange], best: usize) -> bool {
    let margin = MARGIN * rows.len() as f32;
    if rows.is_empty() || rows.len() != ranges.len() {
        return false;
    }
    let outside: f32 = rows
        .iter()
        .zip(ranges)
        .enumerate()
        .map(|(t, (row, &range))| worst_gain_over_outside(t, *row, best, range))
        .sum();
    if outside.is_nan() || outside <= margin {
        return false;
    }
    let intervals: Vec<(f32, f32)> = rows
        .iter()
        .zip(ranges)
        .enumerate()
        .map(|(t, (row, &range))| range_interval(t, *row, range))
        .collect();
    // Against each other shortlisted reference the fused difference is linear in each row's
    // 1/range, so its least value over the box of allowed ranges is at a corner: a gain weighed
    // by the widest range, a loss by the narrowest.
    (0..refs.len()).filter(|&i| i != best).all(|i| {
        let least: f32 = rows
            .iter()
            .zip(&intervals)
            .map(|(row, &(narrowest, widest))| {
                let d = row[best] - row[i];
                if d >= 0.0 {
                    if widest.is_finite() && widest > 0.0 {
                        d / widest
                    } else {
                        0.0
                    }
                } else if narrowest > 0.0 {
                    d / narrowest
                } else {
                    f32::NEG_INFINITY
                }
            })
            .sum();
        least > margin
    })
}

/// How techniques are fused: multi-process fusion over every reference (the default, and the
/// reference), or over the base's shortlist of `k` references (`shortlist:K`). Written, parsed
/// and stored (serde) as that text.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Fusion {
    /// MPF over every reference.
    #[default]
    Mpf,
    /// MPF over the base technique's `k` best references.
    Shortlist {
        /// The shortlist's length (at least 1).
        k: usize,
    },
}

impl std::fmt::Display for Fusion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fusion::Mpf => write!(f, "mpf"),
            Fusion::Shortlist { k } => write!(f, "shortlist:{k}"),
        }
    }
}

impl std::str::FromStr for Fusion {
    type Err = crate::FusionError;

    fn from_str(text: &str) -> Result<Self, crate::FusionError> {
        if text == "mpf" {
            return Ok(Fusion::Mpf);
        }
        let k = text
            .strip_prefix("shortlist:")
            .and_then(|k| k.parse::<usize>().ok())
            .filter(|&k| k >= 1);
        k.map(|k| Fusion::Shortlist { k })
            .ok_or_else(|| crate::FusionError::BadFusion {
                text: text.to_owned(),
            })
    }
}

impl Fusion {
    /// Whether this is MPF over every reference, the default.
    pub fn is_mpf(&self) -> bool {
        *self == Fusion::Mpf
    }
}

impl TryFrom<String> for Fusion {
    type Error = crate::FusionError;

    fn try_from(text: String) -> Result<Self, crate::FusionError> {
        text.parse()
    }
}

impl From<Fusion> for String {
    fn from(fusion: Fusion) -> String {
        fusion.to_string()
    }
}

/// How a shortlist fusion of every query went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct ShortlistStats {
    /// Queries fused.
    pub n_queries: usize,
    /// Those whose top-1 the certificate proves is exact MPF's.
    pub certified: usize,
    /// Those whose top-1 is not exact MPF's (known when every reference's scores are at hand,
    /// as from whole matrices).
    pub moved: usize,
}

impl std::fmt::Display for ShortlistStats {
    /// `the top-1 of C of N queries certified exact MPF's (P %); M differ from exact MPF's`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the top-1 of {} of {} queries certified exact MPF's ({:.1} %); {} differ from exact MPF's",
            self.certified,
            self.n_queries,
            100.0 * self.certified as f64 / self.n_queries.max(1) as f64,
            self.moved
        )
    }
}

/// The score every reference outside a query's shortlist gets in a fused matrix: below every
/// fused score (those are sums of values in [0, 1]), so rankings of the matrix rank the
/// shortlist first, in its fused order.
pub const OUTSIDE: f32 = -1.0;

/// Shortlist fusion of whole rows, streamed in blocks of `block_rows` queries (`sources[0]` the
/// base): per query, the base's top `k` as the exact backend finds them (its whole row, whose
/// minimum and maximum it then knows), the others' scores at those references, and
/// [`fuse_shortlist_sampled`] with `ranges` for the others, each normalised over the shortlist
/// and the map's [`range_sample`]. `on_block(start, fused, best)` gets each
/// block's fused rows ([`OUTSIDE`] off the shortlist) and bests. Since the rows are whole, each
/// best is also compared with exact MPF's ([`ShortlistStats::moved`]). With `k` at least the
/// number of references the fused rows are [`crate::fuse_streamed`]'s, bit for bit.
pub fn fuse_shortlist_streamed<S: crate::RowSource>(
    sources: &mut [S],
    block_rows: usize,
    k: usize,
    ranges: &[RowRange],
    mut on_block: impl FnMut(
        usize,
        ndarray::ArrayView2<'_, f32>,
        &[ShortlistBest],
    ) -> Result<(), S::Error>,
) -> Result<ShortlistStats, S::Error> {
    use rayon::prelude::*;
    let (rows, cols) = crate::check_sources(sources)?;
    if cols == 0 && rows > 0 {
        return Err(crate::FusionError::NoReferences.into());
    }
    if k == 0 {
        return Err(crate::FusionError::BadFusion {
            text: "shortlist:0".into(),
        }
        .into());
    }
    if ranges.len() + 1 != sources.len() {
        return Err(crate::FusionError::RangeCount {
            found: ranges.len(),
            expected: sources.len() - 1,
        }
        .into());
    }
    let mut stats = ShortlistStats::default();
    let block_rows = block_rows.max(1);
    for start in (0..rows).step_by(block_rows) {
        let len = block_rows.min(rows - start);
        let blocks = sources
            .iter_mut()
            .map(|s| s.read_rows(start, len))
            .collect::<Result<Vec<_>, _>>()?;
        let mut fused = ndarray::Array2::from_elem((len, cols), OUTSIDE);
        let outcomes: Vec<Result<(ShortlistBest, bool), usize>> = fused
            .axis_iter_mut(ndarray::Axis(0))
            .into_par_iter()
            .enumerate()
            .map(|(q, out)| {
                let rows: Vec<ArrayView1<'_, f32>> = blocks.iter().map(|b| b.row(q)).collect();
                shortlist_row(&rows, k, ranges, out)
            })
            .collect();
        let mut bests = Vec::with_capacity(len);
        for (q, outcome) in outcomes.into_iter().enumerate() {
            let (best, moved) = outcome.map_err(|technique| {
                let views: Vec<_> = blocks.iter().map(|b| b.view()).collect();
                crate::non_finite(&views, technique, q).at_query_offset(start)
            })?;
            stats.certified += usize::from(best.certified);
            stats.moved += usize::from(moved);
            bests.push(best);
        }
        stats.n_queries += len;
        on_block(start, fused.view(), &bests)?;
    }
    Ok(stats)
}

/// Fuses whole matrices as `fusion` says, `matrices[0]` the base: [`crate::fuse`] for MPF;
/// for a shortlist, [`fuse_shortlist_streamed`] with each other matrix bounded by its own range
/// ([`source_bounds`]), the fused rows [`OUTSIDE`] off each query's shortlist, and how the
/// shortlist went (`None` for MPF). With `k` at least the number of references the matrix is
/// [`crate::fuse`]'s, bit for bit.
pub fn fuse_matrices(
    matrices: &[ndarray::ArrayView2<'_, f32>],
    fusion: Fusion,
) -> Result<(ndarray::Array2<f32>, Option<ShortlistStats>), crate::FusionError> {
    let Fusion::Shortlist { k } = fusion else {
        return Ok((crate::fuse(matrices)?, None));
    };
    let mut sources = matrices.to_vec();
    let (rows, cols) = crate::check_sources(&sources)?;
    let ranges = sources[1..]
        .iter_mut()
        .map(|m| source_bounds(m, FUSED_ROWS))
        .collect::<Result<Vec<_>, _>>()?;
    let mut fused = ndarray::Array2::zeros((rows, cols));
    let stats =
        fuse_shortlist_streamed(&mut sources, FUSED_ROWS, k, &ranges, |start, block, _| {
            fused
                .slice_mut(ndarray::s![start..start + block.nrows(), ..])
                .assign(&block);
            Ok(())
        })?;
    Ok((fused, Some(stats)))
}

/// Queries [`fuse_matrices`] fuses at a time: its block buffers stay a small share of the
/// matrix it returns.
const FUSED_ROWS: usize = 256;

/// Bounds on every score of a source: its minimum and maximum over all its rows, read a block
/// at a time. Bounds a technique's scores on this map, for [`fuse_shortlist_streamed`]'s
/// certificate, where the technique declares none of its own.
pub fn source_bounds<S: crate::RowSource>(
    source: &mut S,
    block_rows: usize,
) -> Result<RowRange, S::Error> {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    let block_rows = block_rows.max(1);
    for start in (0..source.n_rows()).step_by(block_rows) {
        let len = block_rows.min(source.n_rows() - start);
        for &s in source.read_rows(start, len)?.iter() {
            lo = lo.min(s);
            hi = hi.max(s);
        }
    }
    Ok(if lo <= hi {
        RowRange::Bounded { lo, hi }
    } else {
        RowRange::Unknown
    })
}

/// One query of [`fuse_shortlist_streamed`]: its fused shortlist written into `out` (whose
/// other entries stay), its best, and whether that differs from exact MPF's over `rows`.
fn shortlist_row(
    rows: &[ArrayView1<'_, f32>],
    k: usize,
    ranges: &[RowRange],
    mut out: ArrayViewMut1<'_, f32>,
) -> Result<(ShortlistBest, bool), usize> {
    let base = rows[0];
    let refs = crate::top_k(base, k);
    let (min, max) = base
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &s| {
            (lo.min(s), hi.max(s))
        });
    let all_ranges: Vec<RowRange> = std::iter::once(RowRange::Exact { min, max })
        .chain(ranges.iter().copied())
        .collect();
    let picked: Vec<ndarray::Array1<f32>> = rows
        .iter()
        .map(|r| refs.iter().map(|&i| r[i]).collect())
        .collect();
    let views: Vec<ArrayView1<'_, f32>> = picked.iter().map(|r| r.view()).collect();
    let sample = range_sample(base.len());
    let sampled: Vec<Option<(f32, f32)>> = rows
        .iter()
        .map(|r| Some(sampled_range(*r, &refs, &sample)))
        .collect();
    let mut fused = ndarray::Array1::zeros(refs.len());
    let best = fuse_shortlist_sampled(
        &refs,
        &views,
        &all_ranges,
        &sampled,
        base.len(),
        true,
        fused.view_mut(),
    )?
    .ok_or(0usize)?;
    for (&r, &f) in refs.iter().zip(&fused) {
        out[r] = f;
    }
    let mut exact = ndarray::Array1::zeros(base.len());
    fuse_row_into(rows, exact.view_mut())?;
    let moved = crate::argmax(exact.view()) != Some(best.ref_idx);
    Ok((best, moved))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{argmax, fuse_row_into, top_k};
    use ndarray::{Array1, Array2};
    use proptest::prelude::*;

    /// Exact MPF's best of one query and the shortlist's, with its certificate, where the base's
    /// range is known exactly and the others' bounded by `bounds`.
    fn both(rows: &[Array1<f32>], k: usize, bounds: (f32, f32)) -> (usize, ShortlistBest) {
        both_sampled(rows, k, bounds, &[])
    }

    /// [`both`], the others normalised over the shortlist and the references `sample`.
    fn both_sampled(
        rows: &[Array1<f32>],
        k: usize,
        bounds: (f32, f32),
        sample: &[usize],
    ) -> (usize, ShortlistBest) {
        let views: Vec<ArrayView1<'_, f32>> = rows.iter().map(|r| r.view()).collect();
        let mut all = Array1::zeros(rows[0].len());
        fuse_row_into(&views, all.view_mut()).unwrap();
        let exact = argmax(all.view()).unwrap();
        let refs = top_k(rows[0].view(), k);
        let picked: Vec<Array1<f32>> = rows
            .iter()
            .map(|r| refs.iter().map(|&i| r[i]).collect())
            .collect();
        let picked_views: Vec<ArrayView1<'_, f32>> = picked.iter().map(|r| r.view()).collect();
        let base = &rows[0];
        let mut ranges = vec![RowRange::Exact {
            min: base.fold(f32::INFINITY, |a, &b| a.min(b)),
            max: base.fold(f32::NEG_INFINITY, |a, &b| a.max(b)),
        }];
        ranges.extend((1..rows.len()).map(|_| RowRange::Bounded {
            lo: bounds.0,
            hi: bounds.1,
        }));
        let sampled: Vec<Option<(f32, f32)>> = if sample.is_empty() {
            Vec::new()
        } else {
            rows.iter()
                .map(|r| Some(sampled_range(r.view(), &refs, sample)))
                .collect()
        };
        let mut fused = Array1::zeros(refs.len());
        let best = fuse_shortlist_sampled(
            &refs,
            &picked_views,
            &ranges,
            &sampled,
            base.len(),
            true,
            fused.view_mut(),
        )
        .unwrap()
        .unwrap();
        (exact, best)
    }

    /// Rows of scores in [-1, 1], a few values repeating so that ties occur.
    fn rows_strategy() -> impl Strategy<Value = (Vec<Array1<f32>>, usize)> {
        (2usize..4, 2usize..60).prop_flat_map(|(t, n)| {
            (
                proptest::collection::vec(
                    proptest::collection::vec(prop_oneof![-1.0f32..=1.0, Just(0.5f32)], n),
                    t,
                ),
                1..=n,
            )
                .prop_map(|(rows, k)| (rows.into_iter().map(Array1::from).collect(), k))
        })
    }

    proptest! {
        /// A certified top-1 is exact MPF's: the certificate is never wrong.
        #[test]
        fn a_certified_best_is_exact_mpfs((rows, k) in rows_strategy()) {
            let (exact, best) = both(&rows, k, (-1.0, 1.0));
            if best.certified {
                prop_assert_eq!(best.ref_idx, exact);
            }
        }

        /// A certified top-1 is exact MPF's also when the others are normalised over a sample
        /// of references besides the shortlist (which changes the best, not the proof).
        #[test]
        fn a_certified_best_is_exact_mpfs_with_a_sample(
            (rows, k) in rows_strategy(), every in 1usize..7,
        ) {
            let sample: Vec<usize> = (0..rows[0].len()).step_by(every).collect();
            let (exact, best) = both_sampled(&rows, k, (-1.0, 1.0), &sample);
            if best.certified {
                prop_assert_eq!(best.ref_idx, exact);
            }
        }

        /// A shortlist of every reference is exact MPF, bit for bit, and certified.
        #[test]
        fn a_whole_shortlist_is_exact_mpf((rows, _k) in rows_strategy()) {
            let n = rows[0].len();
            let (exact, best) = both(&rows, n, (-1.0, 1.0));
            prop_assert_eq!(best.ref_idx, exact);
            prop_assert!(best.certified);
        }
    }

    #[test]
    fn streamed_shortlists_of_every_reference_are_mpf_bit_for_bit() {
        let a = Array2::from_shape_fn((9, 13), |(q, r)| ((q * 7 + r * 3) % 11) as f32 / 10.0);
        let b = Array2::from_shape_fn((9, 13), |(q, r)| ((q * 5 + r * 2) % 7) as f32 / 6.0 - 0.5);
        let mut whole = Vec::new();
        crate::fuse_streamed(&mut [a.view(), b.view()], 4, |_, f| {
            whole.extend(f.iter().copied());
            Ok(())
        })
        .unwrap();
        let bounds = [RowRange::Bounded { lo: -0.5, hi: 0.5 }];
        let mut short = Vec::new();
        let stats =
            fuse_shortlist_streamed(&mut [a.view(), b.view()], 4, 13, &bounds, |_, f, best| {
                short.extend(f.iter().copied());
                assert!(best.iter().all(|b| b.certified));
                Ok(())
            })
            .unwrap();
        assert_eq!(
            whole.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            short.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(
            stats,
            ShortlistStats {
                n_queries: 9,
                certified: 9,
                moved: 0
            }
        );
        // A shortlist of 3: references outside score OUTSIDE, and every certified best is
        // exact MPF's (so certified + moved never exceeds the queries).
        let stats = fuse_shortlist_streamed(&mut [a.view(), b.view()], 4, 3, &bounds, |_, f, _| {
            assert!(
                f.rows()
                    .into_iter()
                    .all(|r| r.iter().filter(|&&v| v != OUTSIDE).count() <= 3)
            );
            Ok(())
        })
        .unwrap();
        assert!(
            stats.certified + stats.moved <= stats.n_queries,
            "{stats:?}"
        );
        assert_eq!(
            "shortlist:100".parse::<Fusion>(),
            Ok(Fusion::Shortlist { k: 100 })
        );
        assert_eq!(Fusion::Shortlist { k: 7 }.to_string(), "shortlist:7");
        assert!("shortlist:0".parse::<Fusion>().is_err());
        assert_eq!("mpf".parse::<Fusion>(), Ok(Fusion::Mpf));
    }

    #[test]
    fn whole_matrices_fuse_as_mpf_with_every_reference_and_rank_the_shortlist_first() {
        let a = Array2::from_shape_fn((6, 10), |(q, r)| ((q * 7 + r * 3) % 11) as f32 / 10.0);
        let b = Array2::from_shape_fn((6, 10), |(q, r)| ((q * 5 + r * 2) % 7) as f32 / 6.0);
        let m = [a.view(), b.view()];
        let exact = crate::fuse(&m).unwrap();
        let bits = |x: &Array2<f32>| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let (mpf, none) = fuse_matrices(&m, Fusion::Mpf).unwrap();
        assert_eq!((bits(&mpf), none), (bits(&exact), None));
        // K at or past the references: MPF's bits, every top-1 certified.
        for k in [10, 11] {
            let (whole, stats) = fuse_matrices(&m, Fusion::Shortlist { k }).unwrap();
            assert_eq!(bits(&whole), bits(&exact));
            let stats = stats.unwrap();
            assert_eq!((stats.n_queries, stats.certified, stats.moved), (6, 6, 0));
        }
        // K = 3: each row's three shortlisted references hold their fused scores, the rest
        // OUTSIDE, and the shortlist is the base's top 3.
        let (short, _) = fuse_matrices(&m, Fusion::Shortlist { k: 3 }).unwrap();
        for (q, row) in short.outer_iter().enumerate() {
            let mut kept: Vec<usize> = (0..10).filter(|&r| row[r] != OUTSIDE).collect();
            let mut top = top_k(a.row(q), 3);
            kept.sort_unstable();
            top.sort_unstable();
            assert_eq!(kept, top, "query {q}");
            assert!(kept.iter().all(|&r| row[r] >= 0.0));
        }
        // Shapes are checked as MPF checks them.
        let narrow = Array2::<f32>::zeros((6, 9));
        assert!(fuse_matrices(&[a.view(), narrow.view()], Fusion::Shortlist { k: 3 }).is_err());
    }

    #[test]
    fn fusion_is_stored_as_its_text() {
        let json = |f: Fusion| serde_json::to_string(&f).unwrap();
        assert_eq!(json(Fusion::Shortlist { k: 100 }), "\"shortlist:100\"");
        assert_eq!(json(Fusion::Mpf), "\"mpf\"");
        let back: Fusion = serde_json::from_str("\"shortlist:5\"").unwrap();
        assert_eq!(back, Fusion::Shortlist { k: 5 });
        let bad = serde_json::from_str::<Fusion>("\"shortlist:-1\"").unwrap_err();
        assert!(bad.to_string().contains("shortlist:-1"), "{bad}");
    }

    #[test]
    fn a_clear_winner_is_certified_and_a_close_one_is_not() {
        // Reference 0 leads the base by far and the other technique agrees: nothing outside the
        // shortlist of 2 can overtake it.
        let base = Array1::from(vec![0.9f32, 0.8, 0.1, 0.0, 0.05]);
        let other = Array1::from(vec![0.95f32, 0.2, 0.3, 0.1, 0.0]);
        let (exact, best) = both(&[base.clone(), other], 2, (-1.0, 1.0));
        assert_eq!((exact, best.ref_idx, best.certified), (0, 0, true));
        // The other technique barely prefers the shortlist's best: a reference outside scoring 1
        // under it could win, so no certificate (though the answer happens to be right).
        let other = Array1::from(vec![0.1f32, 0.0, 0.05, 0.02, 0.03]);
        let (exact, best) = both(&[base, other], 2, (-1.0, 1.0));
        assert_eq!((exact, best.ref_idx, best.certified), (0, 0, false));
    }

    #[test]
    fn bounds_that_overflow_break_or_not_from_the_index_certify_nothing() {
        // The review's counterexample: `hi - s_min` overflows; exact MPF picks reference 2.
        let base = Array1::from(vec![1.0f32, 0.8, 0.8, 0.0]);
        let other = Array1::from(vec![0.0f32, -2e38, 1.4e38, 0.0]);
        let refs = top_k(base.view(), 2);
        let rows = [base.slice(ndarray::s![..2]), other.slice(ndarray::s![..2])];
        let ranges = [
            RowRange::Exact { min: 0.0, max: 1.0 },
            RowRange::Bounded {
                lo: -2e38,
                hi: 2e38,
            },
        ];
        let mut fused = Array1::zeros(2);
        let best = fuse_shortlist(&refs, &rows, &ranges, 4, true, fused.view_mut())
            .unwrap()
            .unwrap();
        assert!(!best.certified, "{best:?}");
        // A clear winner, but a score outside its declared bounds, or a shortlist not known to
        // be the true top K: no certificate.
        let base = Array1::from(vec![0.9f32, 0.8, 0.1, 0.0, 0.05]);
        let other = Array1::from(vec![0.95f32, 0.2, 0.3, 0.1, 0.0]);
        let refs = top_k(base.view(), 2);
        let rows = [base.slice(ndarray::s![..2]), other.slice(ndarray::s![..2])];
        let exact = RowRange::Exact { min: 0.0, max: 0.9 };
        for (range, exact_top_k) in [
            (RowRange::Bounded { lo: -1.0, hi: 1.0 }, true),
            (RowRange::Bounded { lo: -1.0, hi: 0.9 }, true),
            (RowRange::Bounded { lo: -1.0, hi: 1.0 }, false),
        ] {
            let best = fuse_shortlist(
                &refs,
                &rows,
                &[exact, range],
                5,
                exact_top_k,
                fused.view_mut(),
            )
            .unwrap()
            .unwrap();
            let expected = exact_top_k && range == (RowRange::Bounded { lo: -1.0, hi: 1.0 });
            assert_eq!(best.certified, expected, "{range:?} {exact_top_k}");
        }
    }

    #[test]
    fn unknown_ranges_certify_nothing_short_of_the_whole_shortlist() {
        let base = Array1::from(vec![0.9f32, 0.1, 0.0]);
        let other = Array1::from(vec![1.0f32, 0.0, 0.0]);
        let refs = top_k(base.view(), 2);
        let rows = [base.slice(ndarray::s![..2]), other.slice(ndarray::s![..2])];
        let mut fused = Array1::zeros(2);
        let ranges = [RowRange::Unknown, RowRange::Unknown];
        let best = fuse_shortlist(&refs, &rows, &ranges, 3, true, fused.view_mut())
            .unwrap()
            .unwrap();
        assert_eq!((best.ref_idx, best.certified), (0, false));
    }
}
