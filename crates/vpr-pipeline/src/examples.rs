//! What the strategies matched on one dataset, for pictures: the rankings of the base, ours
//! (the base fused with the candidate chosen per query) and the best average pair, and a few
//! example test queries for the report's match panels.

use ndarray::{Array2, ArrayView2};
use vpr_eval::EvalError;
use vpr_eval::report::ExampleQuery;

use crate::Result;
use crate::evaluation::{Choices, best_average_pair};
use crate::experiment::{DatasetData, ExperimentRun};

/// Example queries per dataset in `report.json`'s match panels.
pub const EXAMPLES_PER_DATASET: usize = 3;

/// The rankings of three of Table II's strategies on one dataset.
#[derive(Debug, Clone)]
pub struct StrategyScores {
    /// The base technique's similarity.
    pub base: Array2<f32>,
    /// Per query, the base fused with the candidate ours chose for it.
    pub ours: Array2<f32>,
    /// The base fused with the best average pair's candidate.
    pub best_pair: Array2<f32>,
    /// That candidate's name.
    pub best_pair_name: String,
    /// The candidate ours chose for each query, by name.
    pub chosen: Vec<String>,
}

/// Multi-process fusion of two matrices, errors naming the dataset.
fn fuse_pair(dataset: &str, a: ArrayView2<'_, f32>, b: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
    vpr_fusion::fuse(&[a, b]).map_err(|source| {
        EvalError::Fusion {
            dataset: dataset.to_owned(),
            source,
        }
        .into()
    })
}

impl ExperimentRun<'_> {
    /// The base's, ours' and the best average pair's rankings on `data[index]`, ours from
    /// `choices[index]` (the classifier's choices of every dataset, in `data`'s order).
    pub fn strategy_scores(
        &self,
        data: &[DatasetData<'_>],
        choices: &[Choices],
        index: usize,
    ) -> Result<StrategyScores> {
        let exp = self.experiment();
        let d = &data[index];
        let base = self.similarity(d.sd, &exp.base)?;
        let names = self.candidate_names();
        let average = best_average_pair(data, names.len());
        let chosen = &choices[index].chosen;
        let mut ours = Array2::<f32>::zeros(base.dim());
        let mut best_pair = None;
        for (c, entry) in exp.candidates.iter().enumerate() {
            let picked = chosen.contains(&c);
            if !picked && c != average {
                continue;
            }
            let fused = fuse_pair(&d.name, base.view(), self.similarity(d.sd, entry)?.view())?;
            for (q, _) in chosen.iter().enumerate().filter(|&(_, &x)| x == c) {
                ours.row_mut(q).assign(&fused.row(q));
            }
            if c == average {
                best_pair = Some(fused);
            }
        }
        let best_pair = match best_pair {
            Some(m) => m,
            None => fuse_pair(
                &d.name,
                base.view(),
                self.similarity(d.sd, &exp.candidates[average])?.view(),
            )?,
        };
        Ok(StrategyScores {
            base,
            ours,
            best_pair,
            best_pair_name: names[average].clone(),
            chosen: chosen.iter().map(|&c| names[c].clone()).collect(),
        })
    }

    /// Up to `per_dataset` test queries of every dataset for the report's match panels: all
    /// but one where ours is right and the base wrong (spread evenly along the test split), one
    /// where ours is wrong, and queries both get right where there are too few of those; listed
    /// in query order.
    pub fn examples(
        &self,
        data: &[DatasetData<'_>],
        choices: &[Choices],
        per_dataset: usize,
    ) -> Result<Vec<ExampleQuery>> {
        let mut out = Vec::new();
        for (index, d) in data.iter().enumerate() {
            let test: Vec<usize> = d.splits.test.clone().collect();
            if test.is_empty() || per_dataset == 0 {
                continue;
            }
            let scores = self.strategy_scores(data, choices, index)?;
            let gt = d.sd.ds.ground_truth();
            let top1 = |m: &Array2<f32>, q: usize| vpr_fusion::argmax(m.row(q)).unwrap_or(0);
            let example = |q: usize| {
                let (base_top1, ours_top1) = (top1(&scores.base, q), top1(&scores.ours, q));
                let correct = gt
                    .correct(q)
                    .iter()
                    .copied()
                    .filter(|&r| r < scores.ours.ncols())
                    .min_by_key(|&r| vpr_eval::rank_of_first_correct(scores.ours.row(q), &[r]));
                ExampleQuery {
                    dataset: d.name.clone(),
                    query: q,
                    chosen: scores.chosen[q].clone(),
                    base_top1,
                    ours_top1,
                    correct,
                    base_correct: gt.is_correct(q, base_top1),
                    ours_correct: gt.is_correct(q, ours_top1),
                }
            };
            let all: Vec<ExampleQuery> = test.iter().map(|&q| example(q)).collect();
            out.extend(pick(&all, per_dataset));
        }
        Ok(out)
    }
}

/// The report's choice among one dataset's test queries (see [`ExperimentRun::examples`]).
fn pick(all: &[ExampleQuery], n: usize) -> Vec<ExampleQuery> {
    let kind = |f: &dyn Fn(&ExampleQuery) -> bool| -> Vec<&ExampleQuery> {
        all.iter().filter(|e| f(e)).collect()
    };
    let fixed = kind(&|e| e.ours_correct && !e.base_correct);
    let failed = kind(&|e| !e.ours_correct && e.correct.is_some());
    let both = kind(&|e| e.ours_correct && e.base_correct);
    // Evenly spaced along the test split, so that the panels do not all show one stretch.
    let spread = |from: &[&ExampleQuery], k: usize| -> Vec<ExampleQuery> {
        let k = k.min(from.len());
        (0..k).map(|i| from[i * from.len() / k].clone()).collect()
    };
    let mut picked = spread(&fixed, n.saturating_sub(1).max(1));
    if picked.len() < n {
        picked.extend(spread(&failed, 1));
    }
    if picked.len() < n {
        picked.extend(spread(&both, n - picked.len()));
    }
    picked.sort_by_key(|e| e.query);
    picked.truncate(n);
    picked
}

#[cfg(test)]
mod tests {
    use super::*;

    fn e(query: usize, base_correct: bool, ours_correct: bool) -> ExampleQuery {
        ExampleQuery {
            dataset: "d".into(),
            query,
            chosen: "c".into(),
            base_top1: 0,
            ours_top1: 0,
            correct: Some(0),
            base_correct,
            ours_correct,
        }
    }

    #[test]
    fn fixed_queries_first_then_one_failure_then_both_right() {
        let all: Vec<ExampleQuery> = (0..10)
            .map(|q| e(q, q % 3 == 0, q % 3 != 1 || q == 4))
            .collect();
        // Fixed (ours right, base wrong): 2, 4, 5, 8; failed: 1, 7; both right: 0, 3, 6, 9.
        let picked: Vec<usize> = pick(&all, 3).iter().map(|e| e.query).collect();
        assert_eq!(picked, vec![1, 2, 5]);
        let picked: Vec<usize> = pick(&all, 8).iter().map(|e| e.query).collect();
        assert_eq!(picked, vec![0, 1, 2, 3, 4, 5, 6, 8]);
        assert!(pick(&all[..0], 3).is_empty());
    }
}
