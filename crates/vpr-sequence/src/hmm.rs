//! The hidden Markov model of multi-process fusion (Hausler, Jacobson and Milford,
//! "Multi-Process Fusion: Visual Place Recognition Using Multiple Image Processing Methods",
//! RA-L 2019) over a matrix of observations: the hidden state of query `t` is its reference
//! `x_t`, the observation of state `j` the query's (fused, min–max normalised) score `F_t(j)`,
//! and a transition from `x_{t−1} = i` to `x_t = j` is allowed when the step `j − i` lies in
//! `step_min..=step_max`, all allowed steps equally likely.
//!
//! With emission likelihoods `∝ exp(β·F_t(j))` for any `β > 0` and uniform transitions, the
//! most likely path is the allowed path of largest `Σ_t F_t(x_t)`: Viterbi decoding is that
//! max-sum, computed in f64 with ties to the lower reference. Each query's scores are the
//! max-marginals, the best path score through `(t, j)` less the best path's, so they are `0` on
//! the decoded path (where the best path is unique), negative elsewhere and `-inf` where no
//! allowed path passes; Recall@N ranks references by them.
//!
//! The online variant ([`OnlineHmm`]) decides query `t − lag` when query `t` arrives, by the
//! max-marginals of the queries so far; it keeps `lag + 1` rows, and with `lag` at least the
//! stream's length it gives [`Hmm::run`]'s scores, and its matches wherever the best path is
//! unique (it takes each row's best max-marginal, the offline decoding backtraces).
//!
//! A stream no allowed path fits (more queries than the steps can cross the references in)
//! falls back to single frames: each query's scores are its observations less their maximum.
//!
//! The defaults (steps `1..=2`, a lag of 5) are this toolkit's choice, not the paper's (which
//! sets its window per dataset): the queries move forward along the reference route at one to
//! two references per query (equal frame rates, or the query's faster). A window that lets the
//! path stop (`step_min = 0`) lets it park on a reference that resembles every query: on
//! gardens-point-thumbs with `hog-128`, Recall@1 0.03 with steps `0..=2` and 1.00 with `1..=2`
//! (0.27 frame by frame). Set `step_min = 0` or below for queries slower than the references.

use std::collections::VecDeque;

use ndarray::ArrayView2;
use serde::{Deserialize, Serialize};

use crate::{MatchRow, Matches, SequenceError, argmax, finite_block, param};

/// Widest window of steps accepted.
const MAX_WINDOW: i64 = 10_000;
/// Longest lag accepted.
const MAX_LAG: usize = 100_000;

/// The model's parameters as given; [`validate`](Self::validate) checks them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HmmParams {
    /// Smallest step of the reference from one query to the next (1; 0 lets the path stop).
    pub step_min: i64,
    /// Largest step (2).
    pub step_max: i64,
    /// Queries the online variant waits before deciding one (5).
    pub lag: usize,
}

impl Default for HmmParams {
    fn default() -> Self {
        HmmParams {
            step_min: 1,
            step_max: 2,
            lag: 5,
        }
    }
}

impl HmmParams {
    /// Checks the parameters: `step_min ≤ step_max`, a window of at most 10,000 steps, a lag of
    /// at most 100,000 queries.
    pub fn validate(&self) -> Result<Hmm, SequenceError> {
        if self.step_min > self.step_max {
            return Err(param(
                "step_min",
                format!("is {}, above step_max {}", self.step_min, self.step_max),
            ));
        }
        if self.step_min.abs() > MAX_WINDOW * 100 {
            return Err(param(
                "step_min",
                format!("is {}, beyond ±{}", self.step_min, MAX_WINDOW * 100),
            ));
        }
        if self.step_max.saturating_sub(self.step_min) >= MAX_WINDOW
            || self.step_max.abs() > MAX_WINDOW * 100
        {
            return Err(param(
                "step_max",
                format!(
                    "makes a window {}..={} wider than {MAX_WINDOW} steps or too far out",
                    self.step_min, self.step_max
                ),
            ));
        }
        if self.lag > MAX_LAG {
            return Err(param(
                "lag",
                format!("is {}, more than {MAX_LAG}", self.lag),
            ));
        }
        Ok(Hmm {
            params: self.clone(),
        })
    }
}

/// The model with checked parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Hmm {
    params: HmmParams,
}

impl Hmm {
    /// The parameters it was made from.
    pub fn params(&self) -> &HmmParams {
        &self.params
    }

    /// `out[j] = obs[j] + max over allowed predecessors i of prev[i]` (`-inf` without one),
    /// and the lowest maximising `i` into `from` when given.
    fn forward_step(
        &self,
        prev: &[f64],
        obs: &[f64],
        out: &mut Vec<f64>,
        mut from: Option<&mut Vec<u32>>,
    ) {
        let n = obs.len() as i64;
        out.clear();
        if let Some(from) = from.as_deref_mut() {
            from.clear();
        }
        for j in 0..n {
            // Predecessors i with j − i in step_min..=step_max.
            let lo = (j - self.params.step_max).max(0);
            let hi = (j - self.params.step_min).min(n - 1);
            // Without a predecessor the state is unreachable; its pointer only stays in range.
            let mut best = (f64::NEG_INFINITY, lo.min(n - 1));
            for i in lo..=hi {
                if prev[i as usize] > best.0 {
                    best = (prev[i as usize], i);
                }
            }
            out.push(obs[j as usize] + best.0);
            if let Some(from) = from.as_deref_mut() {
                from.push(best.1 as u32);
            }
        }
    }

    /// `out[i] = max over allowed successors j of (obs[j] + next[j])` (`-inf` without one).
    fn backward_step(&self, next: &[f64], obs: &[f64], out: &mut Vec<f64>) {
        let n = obs.len() as i64;
        out.clear();
        for i in 0..n {
            let lo = (i + self.params.step_min).max(0);
            let hi = (i + self.params.step_max).min(n - 1);
            let mut best = f64::NEG_INFINITY;
            for j in lo..=hi {
                best = best.max(obs[j as usize] + next[j as usize]);
            }
            out.push(best);
        }
    }

    /// Decodes every query of `observations` (queries × references, in the order they were
    /// taken): the Viterbi path and the max-marginals.
    pub fn run(&self, observations: ArrayView2<'_, f32>) -> Result<Matches, SequenceError> {
        let mut stream = self.stream();
        stream.push(observations)?;
        Ok(stream.finish())
    }

    /// A stream that takes the queries a block at a time and decodes at the end.
    pub fn stream(&self) -> HmmStream<'_> {
        HmmStream {
            hmm: self,
            n_refs: None,
            observations: Vec::new(),
            alpha: Vec::new(),
            pointers: Vec::new(),
        }
    }

    /// The online variant, deciding each query `lag` queries late.
    pub fn online(&self) -> OnlineHmm<'_> {
        OnlineHmm {
            hmm: self,
            n_refs: None,
            last_alpha: None,
            window: VecDeque::new(),
            pushed: 0,
            decided: 0,
        }
    }

    /// Max-marginals of the rows of `window` (observations and forward scores, oldest first)
    /// given no observation after its last: the best path score through each state less the
    /// best path's, oldest row first; and the states that maximise them. With `first_only`,
    /// the oldest row's alone.
    fn window_rows(
        &self,
        window: &VecDeque<(Vec<f64>, Vec<f64>)>,
        first: usize,
        first_only: bool,
    ) -> Vec<MatchRow> {
        let Some((last_obs, _)) = window.back() else {
            return Vec::new();
        };
        let (mut beta, mut next) = (vec![0.0; last_obs.len()], Vec::new());
        let mut rows = Vec::new();
        for k in (0..window.len()).rev() {
            if k + 1 < window.len() {
                self.backward_step(&beta, &window[k + 1].0, &mut next);
                std::mem::swap(&mut beta, &mut next);
            }
            if !first_only || k == 0 {
                rows.push(marginal_row(first + k, &window[k].1, &beta, &window[k].0));
            }
        }
        rows.reverse();
        rows
    }
}

/// Query `query`'s [`MatchRow`] from its forward and backward scores, or from its
/// observations when no allowed path passes it at all.
fn marginal_row(query: usize, alpha: &[f64], beta: &[f64], obs: &[f64]) -> MatchRow {
    let mu: Vec<f64> = alpha.iter().zip(beta).map(|(a, b)| a + b).collect();
    let best = mu.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (values, best) = if best == f64::NEG_INFINITY {
        (obs, obs.iter().copied().fold(f64::NEG_INFINITY, f64::max))
    } else {
        (mu.as_slice(), best)
    };
    MatchRow {
        query,
        matched: argmax(values),
        scores: values.iter().map(|&m| (m - best) as f32).collect(),
    }
}

/// The offline decoding over a stream: [`push`](Self::push) blocks of queries (the forward
/// pass runs as they come; the observations and back-pointers are kept, as the backtrace needs
/// them), [`finish`](Self::finish) decodes. The result is [`Hmm::run`]'s whatever the blocks.
#[derive(Debug)]
pub struct HmmStream<'h> {
    hmm: &'h Hmm,
    n_refs: Option<usize>,
    observations: Vec<Vec<f64>>,
    alpha: Vec<Vec<f64>>,
    pointers: Vec<Vec<u32>>,
}

impl HmmStream<'_> {
    /// Takes the next block of queries (rows of observation for every reference).
    pub fn push(&mut self, block: ArrayView2<'_, f32>) -> Result<(), SequenceError> {
        let expected = *self.n_refs.get_or_insert(block.ncols());
        if block.ncols() != expected {
            return Err(SequenceError::References {
                got: block.ncols(),
                expected,
            });
        }
        for obs in finite_block(block, self.observations.len())? {
            let (alpha, from) = match self.alpha.last() {
                None => (obs.clone(), Vec::new()),
                Some(prev) => {
                    let (mut alpha, mut from) = (Vec::new(), Vec::new());
                    self.hmm
                        .forward_step(prev, &obs, &mut alpha, Some(&mut from));
                    (alpha, from)
                }
            };
            self.observations.push(obs);
            self.alpha.push(alpha);
            self.pointers.push(from);
        }
        Ok(())
    }

    /// The Viterbi path and every query's max-marginals.
    pub fn finish(self) -> Matches {
        let n_refs = self.n_refs.unwrap_or(0);
        let n = self.observations.len();
        let mut rows = Vec::with_capacity(n);
        let mut beta = vec![0.0; n_refs];
        for t in (0..n).rev() {
            if t + 1 < n {
                let mut next = Vec::new();
                self.hmm
                    .backward_step(&beta, &self.observations[t + 1], &mut next);
                beta = next;
            }
            rows.push(marginal_row(
                t,
                &self.alpha[t],
                &beta,
                &self.observations[t],
            ));
        }
        rows.reverse();
        // The path by back-pointers from the best last state, ties to the lower reference;
        // without an allowed path the single-frame matches stand.
        if let Some(last) = self.alpha.last()
            && last.iter().any(|a| a.is_finite())
        {
            let mut state = argmax(last);
            for t in (0..n).rev() {
                rows[t].matched = state;
                if t > 0 {
                    state = self.pointers[t][state] as usize;
                }
            }
        }
        Matches::from_rows(rows, n_refs)
    }
}

/// The online decoding: [`push`](Self::push) one block of queries at a time and get back the
/// queries decided, each `lag` queries after it arrived; [`finish`](Self::finish) decides the
/// rest as the offline decoding would.
#[derive(Debug)]
pub struct OnlineHmm<'h> {
    hmm: &'h Hmm,
    n_refs: Option<usize>,
    /// The newest query's forward scores.
    last_alpha: Option<Vec<f64>>,
    /// Observations and forward scores of the queries not yet decided, oldest first.
    window: VecDeque<(Vec<f64>, Vec<f64>)>,
    pushed: usize,
    decided: usize,
}

impl OnlineHmm<'_> {
    /// Takes the next queries; returns those now `lag` or more queries old, decided.
    pub fn push(&mut self, block: ArrayView2<'_, f32>) -> Result<Vec<MatchRow>, SequenceError> {
        let expected = *self.n_refs.get_or_insert(block.ncols());
        if block.ncols() != expected {
            return Err(SequenceError::References {
                got: block.ncols(),
                expected,
            });
        }
        let mut out = Vec::new();
        for obs in finite_block(block, self.pushed)? {
            let alpha = match &self.last_alpha {
                None => obs.clone(),
                Some(prev) => {
                    let mut alpha = Vec::new();
                    self.hmm.forward_step(prev, &obs, &mut alpha, None);
                    alpha
                }
            };
            self.last_alpha = Some(alpha.clone());
            self.window.push_back((obs, alpha));
            self.pushed += 1;
            if self.window.len() > self.hmm.params.lag {
                // The oldest row's max-marginals given every query so far.
                let decided = self.hmm.window_rows(&self.window, self.decided, true);
                out.extend(decided.into_iter().next());
                self.decided += 1;
                self.window.pop_front();
            }
        }
        Ok(out)
    }

    /// Decides the queries still waiting, by every query given.
    pub fn finish(self) -> Vec<MatchRow> {
        self.hmm.window_rows(&self.window, self.decided, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise;
    use ndarray::{Array2, s};
    use proptest::prelude::*;

    fn hmm(step_min: i64, step_max: i64, lag: usize) -> Hmm {
        HmmParams {
            step_min,
            step_max,
            lag,
        }
        .validate()
        .unwrap()
    }

    /// The online decoding of `s` a block at a time, gathered.
    fn online(h: &Hmm, s: ArrayView2<'_, f32>, block: usize) -> Matches {
        let mut stream = h.online();
        let mut rows = Vec::new();
        for start in (0..s.nrows().max(1)).step_by(block.max(1)) {
            rows.extend(
                stream
                    .push(s.slice(s![start..(start + block).min(s.nrows()), ..]))
                    .unwrap(),
            );
        }
        rows.extend(stream.finish());
        Matches::from_rows(rows, s.ncols())
    }

    #[test]
    fn bad_parameters_name_the_field() {
        let bad = |p: HmmParams| p.validate().unwrap_err().to_string();
        assert_eq!(
            bad(HmmParams {
                step_min: 3,
                step_max: 1,
                lag: 0
            }),
            "sequence parameter `step_min` is 3, above step_max 1"
        );
        assert!(
            bad(HmmParams {
                step_min: 0,
                step_max: 20_000,
                lag: 0
            })
            .contains("wider than")
        );
        assert!(
            bad(HmmParams {
                lag: 1_000_000,
                ..HmmParams::default()
            })
            .contains("more than")
        );
    }

    #[test]
    fn the_path_is_the_best_allowed_path() {
        // Three queries, four references; steps 0..=1. Single-frame argmaxes 3, 0, 3 are not
        // a path; brute force over every allowed path finds the best sum.
        let s = ndarray::array![
            [0.1f32, 0.2, 0.3, 0.9],
            [0.8, 0.5, 0.0, 0.1],
            [0.0, 0.1, 0.6, 0.7]
        ];
        let h = hmm(0, 1, 0);
        let m = h.run(s.view()).unwrap();
        let mut best = (f64::NEG_INFINITY, vec![]);
        for a in 0..4usize {
            for b in a..(a + 2).min(4) {
                for c in b..(b + 2).min(4) {
                    let sum = f64::from(s[[0, a]]) + f64::from(s[[1, b]]) + f64::from(s[[2, c]]);
                    if sum > best.0 {
                        best = (sum, vec![a, b, c]);
                    }
                }
            }
        }
        assert_eq!(m.matched, best.1);
        // Max-marginals: 0 on the path, below elsewhere, -inf where no allowed path passes
        // (reference 3 at query 0 has no successor within one step but itself).
        for (t, &j) in m.matched.iter().enumerate() {
            assert_eq!(m.scores[[t, j]], 0.0);
            assert!(
                m.scores
                    .row(t)
                    .iter()
                    .enumerate()
                    .all(|(k, &v)| k == j || v < 0.0)
            );
        }
    }

    #[test]
    fn errors_name_the_query_and_the_reference() {
        let h = HmmParams::default().validate().unwrap();
        let mut s = noise(4, 5, 1);
        s[[3, 1]] = f32::INFINITY;
        assert_eq!(
            h.run(s.view()).unwrap_err().to_string(),
            "query 3 has a non-finite score for reference 1"
        );
        let mut stream = h.online();
        stream.push(noise(2, 5, 2).view()).unwrap();
        assert_eq!(
            stream.push(noise(1, 4, 3).view()).unwrap_err(),
            SequenceError::References {
                got: 4,
                expected: 5
            }
        );
        let empty = h.run(Array2::<f32>::zeros((0, 3)).view()).unwrap();
        assert!(empty.matched.is_empty());
        assert_eq!(
            h.run(Array2::<f32>::zeros((2, 0)).view()).unwrap_err(),
            SequenceError::NoReferences { queries: 2 }
        );
        // A failed block changes nothing: the next one carries on from the last good one.
        let h = hmm(-1, 1, 0);
        let mut online = h.online();
        let mut bad = noise(3, 5, 4);
        bad[[2, 0]] = f32::NAN;
        assert!(online.push(bad.view()).is_err());
        assert_eq!(online.push(noise(1, 5, 5).view()).unwrap()[0].query, 0);
    }

    #[test]
    fn a_stream_no_allowed_path_fits_falls_back_to_single_frames() {
        // Steps of one or two cannot cross three references in six queries.
        let s = noise(6, 3, 6);
        for m in [
            HmmParams::default()
                .validate()
                .unwrap()
                .run(s.view())
                .unwrap(),
            online(&HmmParams::default().validate().unwrap(), s.view(), 2),
        ] {
            for q in 0..6 {
                assert_eq!(Some(m.matched[q]), vpr_fusion::argmax(s.row(q)));
                assert!(m.scores.row(q).iter().all(|v| v.is_finite() && *v <= 0.0));
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn a_noisy_diagonal_is_recovered_exactly(
            n_queries in 2usize..60, offset in 0usize..20, speed in 0usize..3, seed in any::<u64>(),
        ) {
            // Speeds 0, 1 and 2 references per query, inside steps 0..=2.
            let n_refs = offset + speed * n_queries + 5;
            let mut s = noise(n_queries, n_refs, seed) * 0.5;
            for q in 0..n_queries {
                s[[q, offset + speed * q]] += 1.0;
            }
            let m = hmm(0, 2, 0).run(s.view()).unwrap();
            let truth: Vec<usize> = (0..n_queries).map(|q| offset + speed * q).collect();
            prop_assert_eq!(&m.matched, &truth);
            // So does the online decoding, a few queries late.
            prop_assert_eq!(online(&hmm(0, 2, 3), s.view(), 4).matched, truth);
        }

        #[test]
        fn reversing_the_queries_reverses_the_path_under_mirrored_steps(
            n_queries in 1usize..40, n_refs in 1usize..30, lo in -3i64..1, width in 0i64..4, seed in any::<u64>(),
        ) {
            let s = noise(n_queries, n_refs, seed);
            let m = hmm(lo, lo + width, 0).run(s.view()).unwrap();
            // Only where some allowed path exists (steps of -3 alone do not fit in 2
            // references): otherwise every state ties at -inf.
            prop_assume!(m.scores.row(0).iter().any(|v| v.is_finite()));
            let reversed = hmm(-lo - width, -lo, 0).run(s.slice(s![..;-1, ..])).unwrap();
            let back: Vec<usize> = reversed.matched.iter().rev().copied().collect();
            prop_assert_eq!(back, m.matched);
        }

        #[test]
        fn reversing_queries_and_references_mirrors_the_path(
            n_queries in 1usize..30, n_refs in 1usize..60, seed in any::<u64>(),
        ) {
            let h = HmmParams::default().validate().unwrap();
            let s = noise(n_queries, n_refs, seed);
            let m = h.run(s.view()).unwrap();
            // Steps of one or two need as many references as queries, less one.
            prop_assume!(m.scores.row(0).iter().any(|v| v.is_finite()));
            let mirrored = h.run(s.slice(s![..;-1, ..;-1])).unwrap();
            let back: Vec<usize> = mirrored.matched.iter().rev().map(|&c| n_refs - 1 - c).collect();
            prop_assert_eq!(back, m.matched);
        }

        #[test]
        fn streamed_equals_whole_and_a_long_lag_decides_as_offline(
            n_queries in 0usize..40, n_refs in 1usize..20, block in 1usize..9, seed in any::<u64>(),
        ) {
            let h = hmm(-1, 2, 1000);
            let s = noise(n_queries, n_refs, seed);
            let whole = h.run(s.view()).unwrap();
            let mut stream = h.stream();
            // An empty stream still gets its (empty) block, which names the references.
            for start in (0..n_queries.max(1)).step_by(block) {
                stream.push(s.slice(s![start..(start + block).min(n_queries), ..])).unwrap();
            }
            prop_assert_eq!(&stream.finish(), &whole);
            let late = online(&h, s.view(), block);
            // Offline, ties between equally good paths go to the lower reference at the end;
            // the max-marginals agree wherever the best path is unique, which noise makes sure.
            prop_assert_eq!(late.matched, whole.matched);
            prop_assert_eq!(late.scores, whole.scores);
        }

        #[test]
        fn without_a_transition_constraint_it_is_the_single_frame_argmax(
            n_queries in 1usize..30, n_refs in 1usize..30, lag in 0usize..4, seed in any::<u64>(),
        ) {
            let h = hmm(-(n_refs as i64), n_refs as i64, lag);
            let s = noise(n_queries, n_refs, seed);
            let argmax: Vec<usize> = s.outer_iter().map(|r| vpr_fusion::argmax(r).unwrap()).collect();
            prop_assert_eq!(&h.run(s.view()).unwrap().matched, &argmax);
            prop_assert_eq!(&online(&h, s.view(), 3).matched, &argmax);
        }
    }
}
