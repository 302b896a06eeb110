//! SeqSLAM (Milford and Wyeth, "SeqSLAM: Visual Route-Based Navigation for Sunny Summer Days
//! and Stormy Winter Nights", ICRA 2012) over a similarity matrix, as OpenSeqSLAM (Niko
//! Sünderhauf, 2013: `doDifferenceMatrixContrastEnhancement`, `doFindMatches`) computes it, with
//! its defaults.
//!
//! 1. Differences: `D = −S` (any decreasing affine map of the similarity gives the same result:
//!    the next step is invariant to it).
//! 2. Contrast enhancement: each difference `D[q, i]` becomes `(D[q, i] − μ) / σ`, the mean and
//!    sample standard deviation of `D[q, j]` over the references `j` within `window / 2` of `i`
//!    (clipped at the ends), or `0` where the window holds one value or `σ = 0`. OpenSeqSLAM
//!    then subtracts the matrix's minimum; that shifts every sequence score of a query by the
//!    same amount, so it is left out (and the enhancement of one query needs no other query).
//! 3. Line search: for query `q` and each reference `c`, the sequence of `frames` queries
//!    centred on `q`, `q + t` for `t = −h..=h`, meets reference `c + round(t·v)` at speed `v`
//!    (references per query, `v_min..=v_max` in steps of `v_step`; `round` halves away from
//!    zero); the score of `c` is the smallest sum of enhanced differences along those lines.
//!    A line that leaves the references scores `+∞` (OpenSeqSLAM's row of infinite cost); the
//!    queries of a line past the stream's ends are left out, the same for every `c` of a query.
//!    The match is the `c` of lowest score, ties to the lower index.
//!
//! Where OpenSeqSLAM differs: it starts each line at the sequence's first query and reports
//! `start + ds/2`, so at `v ≠ 1` the reported reference is not on the line; here lines are
//! centred on the query and pass through `c`, which makes the method symmetric (reversing the
//! queries and negating the speeds mirrors every match). It matches only the queries whose
//! whole sequence exists; here the first and last `h` queries use the part of it that does.
//! A query all of whose lines leave the references (fewer references than a sequence needs)
//! falls back to its own enhanced differences (a sequence of one frame).
//!
//! [`Matches::scores`] holds minus the score (`-inf` for a line that leaves the references).

use std::collections::VecDeque;

use ndarray::ArrayView2;
use serde::{Deserialize, Serialize};

use crate::{MatchRow, Matches, SequenceError, finite_block, param};

/// Most speeds a search may try: each costs a line per reference and query.
const MAX_SPEEDS: usize = 1000;
/// Widest contrast-enhancement window accepted (references): each costs a pass per difference.
const MAX_WINDOW: usize = 10_000;
/// Longest sequence accepted (frames).
const MAX_FRAMES: usize = 10_001;

/// SeqSLAM's parameters as given (OpenSeqSLAM's defaults); [`validate`](Self::validate) checks
/// them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SeqSlamParams {
    /// References in the contrast-enhancement window (OpenSeqSLAM's `contrastEnhancement.R`,
    /// 10: the reference and five either side); 0 turns the enhancement off.
    pub window: usize,
    /// Queries in a sequence, odd (OpenSeqSLAM's `matching.ds`, 10, spans 11 queries).
    pub frames: usize,
    /// Slowest speed tried, references per query (OpenSeqSLAM's `matching.vmin`, 0.8).
    pub v_min: f64,
    /// Fastest speed tried (`matching.vmax`, 1.2).
    pub v_max: f64,
    /// Step between speeds (`matching.vskip`, 0.1).
    pub v_step: f64,
}

impl Default for SeqSlamParams {
    fn default() -> Self {
        SeqSlamParams {
            window: 10,
            frames: 11,
            v_min: 0.8,
            v_max: 1.2,
            v_step: 0.1,
        }
    }
}

impl SeqSlamParams {
    /// Checks the parameters: `frames` odd and at most 10,001, the speeds finite with
    /// `v_min ≤ v_max`, a positive step when they differ, at most 1,000 speeds.
    pub fn validate(&self) -> Result<SeqSlam, SequenceError> {
        if self.window > MAX_WINDOW {
            return Err(param(
                "window",
                format!("is {}, more than {MAX_WINDOW} references", self.window),
            ));
        }
        if self.frames.is_multiple_of(2) || self.frames > MAX_FRAMES {
            return Err(param(
                "frames",
                format!("is {}, not an odd number up to {MAX_FRAMES}", self.frames),
            ));
        }
        for (field, v) in [("v_min", self.v_min), ("v_max", self.v_max)] {
            if !v.is_finite() || v.abs() > 1e6 {
                return Err(param(field, format!("is {v}, not a finite speed")));
            }
        }
        if self.v_min > self.v_max {
            return Err(param(
                "v_min",
                format!("is {}, above v_max {}", self.v_min, self.v_max),
            ));
        }
        let span = self.v_max - self.v_min;
        let steps = if span == 0.0 {
            0
        } else {
            if !(self.v_step.is_finite() && self.v_step > 0.0) {
                return Err(param(
                    "v_step",
                    format!("is {}, not a positive step", self.v_step),
                ));
            }
            // A step that lands on v_max up to rounding counts it.
            let n = (span / self.v_step + 1e-9).floor();
            if n >= MAX_SPEEDS as f64 {
                return Err(param(
                    "v_step",
                    format!("gives {n} speeds, more than {MAX_SPEEDS}"),
                ));
            }
            n as usize
        };
        let half = (self.frames / 2) as i64;
        let mut lines: Vec<Vec<i64>> = Vec::new();
        for k in 0..=steps {
            let v = self.v_min + k as f64 * self.v_step;
            let line: Vec<i64> = (-half..=half).map(|t| offset(t, v)).collect();
            // Speeds whose rounded lines coincide give the same sums.
            if !lines.contains(&line) {
                lines.push(line);
            }
        }
        Ok(SeqSlam {
            params: self.clone(),
            half: half as usize,
            lines,
        })
    }
}

/// `round(t·v)`, halves away from zero, so that `offset(−t, v) = −offset(t, v)`.
fn offset(t: i64, v: f64) -> i64 {
    let x = t as f64 * v;
    let r = (x.abs() + 0.5).floor();
    (if x < 0.0 { -r } else { r }) as i64
}

/// SeqSLAM with checked parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SeqSlam {
    params: SeqSlamParams,
    /// Queries either side of the centre of a sequence.
    half: usize,
    /// Per distinct speed, the reference offset of each query of the sequence (`−half..=half`).
    lines: Vec<Vec<i64>>,
}

impl SeqSlam {
    /// The parameters it was made from.
    pub fn params(&self) -> &SeqSlamParams {
        &self.params
    }

    /// Queries after a query that its match waits for (the sequence's second half).
    pub fn lag(&self) -> usize {
        self.half
    }

    /// Matches every query of `similarity` (queries × references, in the order they were
    /// taken).
    pub fn run(&self, similarity: ArrayView2<'_, f32>) -> Result<Matches, SequenceError> {
        let mut stream = self.stream();
        let mut rows = stream.push(similarity)?;
        rows.extend(stream.finish());
        Ok(Matches::from_rows(rows, similarity.ncols()))
    }

    /// A stream that takes the queries a block at a time.
    pub fn stream(&self) -> SeqSlamStream<'_> {
        SeqSlamStream {
            spec: self,
            n_refs: None,
            rows: VecDeque::new(),
            first: 0,
            pushed: 0,
            next: 0,
        }
    }

    /// The contrast-enhanced differences of one query's similarity row (see the module docs).
    pub fn enhance(&self, similarity: &[f64]) -> Vec<f64> {
        let n = similarity.len();
        let half = self.params.window / 2;
        if self.params.window == 0 {
            return similarity.iter().map(|s| -s).collect();
        }
        (0..n)
            .map(|i| {
                let window = &similarity[i.saturating_sub(half)..(i + half + 1).min(n)];
                let m = window.len() as f64;
                if window.len() < 2 {
                    return 0.0;
                }
                // Differences are −s: their mean is −mean(s), their deviations those of s.
                let mean = window.iter().map(|s| -s).sum::<f64>() / m;
                let var = window.iter().map(|s| (-s - mean).powi(2)).sum::<f64>() / (m - 1.0);
                let sd = var.sqrt();
                if sd > 0.0 {
                    (-similarity[i] - mean) / sd
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Query `q`'s sequence scores (lowest best, `+∞` for lines that leave the references),
    /// from the enhanced rows of queries `first..` (`rows[k]` is query `first + k`), of
    /// which every query of `q`'s sequence that exists is present.
    fn line_scores(&self, q: usize, first: usize, rows: &VecDeque<Vec<f64>>) -> Vec<f64> {
        let n_refs = rows.front().map_or(0, Vec::len) as i64;
        let last = first + rows.len();
        let ts: Vec<(usize, &Vec<f64>)> = (0..self.params.frames)
            .filter_map(|k| {
                let query = (q + k).checked_sub(self.half)?;
                (query >= first && query < last).then(|| (k, &rows[query - first]))
            })
            .collect();
        (0..n_refs)
            .map(|c| {
                let mut best = f64::INFINITY;
                for line in &self.lines {
                    let mut sum = 0.0;
                    for &(k, row) in &ts {
                        let r = c + line[k];
                        if r < 0 || r >= n_refs {
                            sum = f64::INFINITY;
                            break;
                        }
                        sum += row[r as usize];
                    }
                    best = best.min(sum);
                }
                best
            })
            .collect()
    }

    /// Query `q`'s row of [`Matches`] (see [`line_scores`](Self::line_scores)).
    fn match_row(&self, q: usize, first: usize, rows: &VecDeque<Vec<f64>>) -> MatchRow {
        let mut scores = self.line_scores(q, first, rows);
        if scores.iter().all(|s| s.is_infinite()) {
            scores.clone_from(&rows[q - first]);
        }
        let neg: Vec<f64> = scores.iter().map(|s| -s).collect();
        MatchRow {
            query: q,
            matched: crate::argmax(&neg),
            scores: neg.iter().map(|&s| s as f32).collect(),
        }
    }
}

/// SeqSLAM over a stream of queries: [`push`](Self::push) a block of similarity rows at a
/// time, get back the queries whose whole sequence has arrived; [`finish`](Self::finish) gives
/// the rest. The results are [`SeqSlam::run`]'s whatever the blocks.
#[derive(Debug)]
pub struct SeqSlamStream<'s> {
    spec: &'s SeqSlam,
    n_refs: Option<usize>,
    /// Enhanced rows of queries `first..pushed`: those a sequence still to match may need.
    rows: VecDeque<Vec<f64>>,
    first: usize,
    pushed: usize,
    /// The next query to match.
    next: usize,
}

impl SeqSlamStream<'_> {
    /// Takes the next block of queries (rows of similarity to every reference).
    pub fn push(&mut self, block: ArrayView2<'_, f32>) -> Result<Vec<MatchRow>, SequenceError> {
        let expected = *self.n_refs.get_or_insert(block.ncols());
        if block.ncols() != expected {
            return Err(SequenceError::References {
                got: block.ncols(),
                expected,
            });
        }
        for row in finite_block(block, self.pushed)? {
            self.rows.push_back(self.spec.enhance(&row));
        }
        self.pushed += block.nrows();
        let mut out = Vec::new();
        while self.next + self.spec.half < self.pushed {
            out.push(self.match_next());
        }
        Ok(out)
    }

    /// The queries still waiting for the end of their sequence.
    pub fn finish(mut self) -> Vec<MatchRow> {
        let mut out = Vec::new();
        while self.next < self.pushed {
            out.push(self.match_next());
        }
        out
    }

    /// Matches query `next` and drops the rows no later sequence needs.
    fn match_next(&mut self) -> MatchRow {
        let row = self.spec.match_row(self.next, self.first, &self.rows);
        self.next += 1;
        while self.first + self.spec.half < self.next && !self.rows.is_empty() {
            self.rows.pop_front();
            self.first += 1;
        }
        row
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise;
    use ndarray::{Array2, s};
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Noise in `[0, noise)` with `1` added at `(q, offset + q)`: a route traversed twice at
    /// the same speed, the second time starting `offset` references in.
    fn diagonal(
        n_queries: usize,
        n_refs: usize,
        offset: usize,
        noise: f32,
        seed: u64,
    ) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_fn((n_queries, n_refs), |(q, r)| {
            rng.random::<f32>() * noise + if r == offset + q { 1.0 } else { 0.0 }
        })
    }

    #[test]
    fn defaults_are_openseqslams() {
        let p = SeqSlamParams::default();
        assert_eq!((p.window, p.frames), (10, 11));
        assert_eq!((p.v_min, p.v_max, p.v_step), (0.8, 1.2, 0.1));
        let spec = p.validate().unwrap();
        // Five speeds, four distinct lines: at 0.9 the fifth query is 4.5 → 5 references on,
        // as at 1.0 (rounded to the nearest reference, speeds 0.1 apart are told apart only
        // by a longer sequence).
        assert_eq!(spec.lines.len(), 4);
        assert_eq!(spec.lines[1], vec![-5, -4, -3, -2, -1, 0, 1, 2, 3, 4, 5]);
        assert_eq!(spec.lines[0], vec![-4, -3, -2, -2, -1, 0, 1, 2, 2, 3, 4]);
        assert_eq!(spec.lag(), 5);
    }

    #[test]
    fn bad_parameters_name_the_field() {
        let bad = |p: SeqSlamParams| p.validate().unwrap_err().to_string();
        let d = SeqSlamParams::default();
        assert_eq!(
            bad(SeqSlamParams {
                frames: 10,
                ..d.clone()
            }),
            "sequence parameter `frames` is 10, not an odd number up to 10001"
        );
        assert_eq!(
            bad(SeqSlamParams {
                v_min: 2.0,
                ..d.clone()
            }),
            "sequence parameter `v_min` is 2, above v_max 1.2"
        );
        assert_eq!(
            bad(SeqSlamParams {
                v_step: 0.0,
                ..d.clone()
            }),
            "sequence parameter `v_step` is 0, not a positive step"
        );
        assert_eq!(
            bad(SeqSlamParams {
                v_max: f64::NAN,
                ..d.clone()
            }),
            "sequence parameter `v_max` is NaN, not a finite speed"
        );
        assert!(bad(SeqSlamParams { v_step: 1e-6, ..d }).contains("more than 1000"));
    }

    #[test]
    fn enhancement_is_the_windowed_z_score_of_the_differences() {
        let spec = SeqSlamParams {
            window: 2,
            ..SeqSlamParams::default()
        }
        .validate()
        .unwrap();
        // Windows: {0, 1}, {0, 1, 2}, {1, 2, 3}, {2, 3}. Differences are −s.
        let e = spec.enhance(&[1.0, 3.0, 3.0, 7.0]);
        let z = |x: f64, w: &[f64]| {
            let m = w.iter().sum::<f64>() / w.len() as f64;
            let sd = (w.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (w.len() - 1) as f64).sqrt();
            (x - m) / sd
        };
        let expected = [
            z(-1.0, &[-1.0, -3.0]),
            z(-3.0, &[-1.0, -3.0, -3.0]),
            z(-3.0, &[-3.0, -3.0, -7.0]),
            z(-7.0, &[-3.0, -7.0]),
        ];
        for (a, b) in e.iter().zip(expected) {
            assert!((a - b).abs() < 1e-12, "{e:?}");
        }
        // A flat window enhances to zero.
        assert_eq!(spec.enhance(&[2.0, 2.0, 2.0]), vec![0.0; 3]);
    }

    #[test]
    fn errors_name_the_query_and_the_reference() {
        let spec = SeqSlamParams::default().validate().unwrap();
        let mut s = noise(4, 5, 1);
        s[[2, 3]] = f32::NAN;
        assert_eq!(
            spec.run(s.view()).unwrap_err().to_string(),
            "query 2 has a non-finite score for reference 3"
        );
        let mut stream = spec.stream();
        stream.push(noise(2, 5, 2).view()).unwrap();
        assert_eq!(
            stream.push(noise(2, 6, 3).view()).unwrap_err(),
            SequenceError::References {
                got: 6,
                expected: 5
            }
        );
        let empty = spec.run(Array2::<f32>::zeros((0, 3)).view()).unwrap();
        assert!(empty.matched.is_empty() && empty.scores.dim() == (0, 3));
    }

    #[test]
    fn too_few_references_fall_back_to_one_frame() {
        // Three references cannot hold an 11-frame line at speed 0.8 or more.
        let spec = SeqSlamParams::default().validate().unwrap();
        let s = noise(20, 3, 4);
        let m = spec.run(s.view()).unwrap();
        for q in 0..20 {
            let e = spec.enhance(&s.row(q).iter().map(|&v| f64::from(v)).collect::<Vec<_>>());
            let best = (0..3).min_by(|&a, &b| e[a].total_cmp(&e[b])).unwrap();
            assert_eq!(m.matched[q], best);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn a_noisy_diagonal_is_recovered_exactly(
            n_queries in 12usize..60, offset in 0usize..30, extra in 0usize..20, seed in any::<u64>(),
        ) {
            let s = diagonal(n_queries, offset + n_queries + extra, offset, 0.5, seed);
            let m = SeqSlamParams::default().validate().unwrap().run(s.view()).unwrap();
            let truth: Vec<usize> = (0..n_queries).map(|q| offset + q).collect();
            prop_assert_eq!(m.matched, truth);
        }

        #[test]
        fn reversing_the_queries_reverses_the_matches_under_mirrored_speeds(
            n_queries in 1usize..40, n_refs in 3usize..40, seed in any::<u64>(),
        ) {
            // Two references enhance to exactly ±1/√2, so their sums tie and the tie goes to
            // the lower index, which reversal does not mirror: three or more.
            // Speeds −1, −0.5, 0, 0.5, 1: the set is its own mirror, exactly.
            let spec = SeqSlamParams { frames: 7, v_min: -1.0, v_max: 1.0, v_step: 0.5, ..SeqSlamParams::default() }
                .validate()
                .unwrap();
            let s = noise(n_queries, n_refs, seed);
            let m = spec.run(s.view()).unwrap();
            let reversed = spec.run(s.slice(s![..;-1, ..])).unwrap();
            let back: Vec<usize> = reversed.matched.iter().rev().copied().collect();
            prop_assert_eq!(back, m.matched);
        }

        #[test]
        fn reversing_queries_and_references_mirrors_every_match(
            n_queries in 1usize..40, n_refs in 3usize..40, seed in any::<u64>(),
        ) {
            // Three or more references, as above.
            // The one reordering of the references that keeps a route a route.
            let spec = SeqSlamParams::default().validate().unwrap();
            let s = noise(n_queries, n_refs, seed);
            let m = spec.run(s.view()).unwrap();
            let mirrored = spec.run(s.slice(s![..;-1, ..;-1])).unwrap();
            let back: Vec<usize> = mirrored.matched.iter().rev().map(|&c| n_refs - 1 - c).collect();
            prop_assert_eq!(back, m.matched);
        }

        #[test]
        fn streamed_equals_whole(
            n_queries in 0usize..50, n_refs in 1usize..30, block in 1usize..13, seed in any::<u64>(),
        ) {
            let spec = SeqSlamParams::default().validate().unwrap();
            let s = noise(n_queries, n_refs, seed);
            let whole = spec.run(s.view()).unwrap();
            let mut stream = spec.stream();
            let mut rows = Vec::new();
            for start in (0..n_queries).step_by(block) {
                let got = stream.push(s.slice(s![start..(start + block).min(n_queries), ..])).unwrap();
                // Each query is matched as soon as its sequence is complete.
                prop_assert!(got.iter().all(|r| r.query + spec.lag() < (start + block).min(n_queries)));
                rows.extend(got);
            }
            rows.extend(stream.finish());
            prop_assert_eq!(Matches::from_rows(rows, n_refs), whole);
        }

        #[test]
        fn one_frame_without_enhancement_is_the_single_frame_argmax(
            n_queries in 1usize..30, n_refs in 1usize..30, seed in any::<u64>(),
        ) {
            let spec = SeqSlamParams { window: 0, frames: 1, ..SeqSlamParams::default() }.validate().unwrap();
            let s = noise(n_queries, n_refs, seed);
            let m = spec.run(s.view()).unwrap();
            for q in 0..n_queries {
                prop_assert_eq!(Some(m.matched[q]), vpr_fusion::argmax(s.row(q)));
            }
        }
    }
}
