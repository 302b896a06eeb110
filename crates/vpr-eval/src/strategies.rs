//! The strategies of the paper's Table II and the comparisons beside it, evaluated on every
//! dataset's test split from the similarity matrices, the ground truth and the classifier's
//! choices.
//!
//! A *pair* is the multi-process fusion of the base with one candidate. The strategies:
//! the base alone; the best average training pair (one candidate for every dataset, the highest
//! Recall@1 over the combined training queries); the best dataset-specific pair (chosen on each
//! dataset's own training split; unseen datasets take the best average pair); ours (the pair
//! the classifier predicts, per query); the oracle (per query, the pair that ranks a correct
//! reference best, which needs the ground truth); and brute-force fusion of every technique.

use ndarray::{Array2, ArrayView2};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use vpr_data::{DatasetRole, GroundTruth, Splits};
use vpr_fusion::shortlist::{Fusion, ShortlistStats, fuse_matrices};
use vpr_fusion::{argmax, fuse};

use crate::gate::{Fallback, Gate, GateQuery, calibrate};
use crate::pr::{PrSummary, pr_summary};
use crate::stats::{
    BootstrapParams, BootstrapSpec, Interval, PairedDifference, mean_hit_rate_interval,
    mean_paired_difference,
};
use crate::{EvalError, rank_of_first_correct};

/// The recall cut-offs of the report, as VPR-Bench and the paper give them.
pub const RECALL_AT: [usize; 4] = [1, 5, 10, 20];

/// One way of choosing what to run and fuse for a query.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    /// The base technique alone.
    Base,
    /// The pair with the highest Recall@1 over the combined training queries.
    BestAveragePair,
    /// The pair with the highest Recall@1 on the dataset's own training split.
    BestDatasetPair,
    /// The pair the classifier predicts for each query.
    Ours,
    /// Ours where the classifier is confident enough, a fallback elsewhere
    /// ([`crate::gate`]).
    OursGated,
    /// The pair that ranks a correct reference best for each query (ground truth needed).
    Oracle,
    /// Multi-process fusion of the base and every candidate.
    AllFused,
}

impl Strategy {
    /// Every strategy, in the report's column order.
    pub const ALL: [Strategy; 7] = [
        Strategy::Base,
        Strategy::BestAveragePair,
        Strategy::BestDatasetPair,
        Strategy::Ours,
        Strategy::OursGated,
        Strategy::Oracle,
        Strategy::AllFused,
    ];

    /// The paper's strategies: every one but the gated selector.
    pub const PAPER: [Strategy; 6] = [
        Strategy::Base,
        Strategy::BestAveragePair,
        Strategy::BestDatasetPair,
        Strategy::Ours,
        Strategy::Oracle,
        Strategy::AllFused,
    ];

    /// The column heading used in tables.
    pub fn heading(self) -> &'static str {
        match self {
            Strategy::Base => "base",
            Strategy::BestAveragePair => "best average pair",
            Strategy::BestDatasetPair => "best dataset pair",
            Strategy::Ours => "ours",
            Strategy::OursGated => "ours (gated)",
            Strategy::Oracle => "oracle",
            Strategy::AllFused => "MPF of all",
        }
    }
}

/// What one strategy gives one query.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Outcome {
    /// Rank (0 = first) of the best-ranked correct reference; `None` without a true match.
    pub rank: Option<usize>,
    /// The score of the top-ranked reference (the fused score for fusions).
    pub top1_score: f32,
}

impl Outcome {
    /// Whether a correct reference is among the first `n`.
    pub fn hit(&self, n: usize) -> bool {
        self.rank.is_some_and(|r| r < n)
    }
}

/// One dataset's inputs: every technique's matrix on it, its ground truth, its splits and the
/// classifier's choice per query.
#[derive(Debug, Clone)]
pub struct DatasetInput<'a> {
    /// The dataset's name.
    pub name: String,
    /// Combined (split) or unseen (test only).
    pub role: DatasetRole,
    /// The base technique's query×reference matrix.
    pub base: ArrayView2<'a, f32>,
    /// Each candidate's matrix, in the experiment's candidate order.
    pub candidates: Vec<ArrayView2<'a, f32>>,
    /// The ground truth.
    pub ground_truth: &'a GroundTruth,
    /// Its query splits.
    pub splits: Splits,
    /// The candidate (index) the classifier chose for each query.
    pub chosen: Vec<usize>,
    /// The probability the classifier gave its choice for each query (what the gate
    /// thresholds).
    pub confidence: Vec<f32>,
    /// The choices of the models trained with the other seeds, one list per seed, each with a
    /// choice per query (empty with one seed).
    pub seed_choices: Vec<Vec<usize>>,
    /// Whether its queries and references are routes in the order taken (sequence matching
    /// runs on these only).
    pub sequential: bool,
}

/// The outcomes of every query of one dataset under the base, each pair and all fused.
#[derive(Debug, Clone)]
pub struct DatasetOutcomes {
    /// The base alone, per query.
    pub base: Vec<Outcome>,
    /// `pairs[c][q]`: MPF of the base and candidate `c` on query `q`.
    pub pairs: Vec<Vec<Outcome>>,
    /// MPF of the base and every candidate, per query.
    pub all_fused: Vec<Outcome>,
    /// With a shortlist fusion, how its fused top-1s went over every pair and all fused
    /// (`n_queries` counts each fused query once per strategy matrix); `None` with MPF.
    pub shortlist: Option<ShortlistStats>,
}

/// The outcome of every row of `scores`.
fn outcomes(scores: ArrayView2<'_, f32>, gt: &GroundTruth) -> Vec<Outcome> {
    scores
        .outer_iter()
        .enumerate()
        .map(|(q, row)| Outcome {
            rank: rank_of_first_correct(row, gt.correct(q)),
            top1_score: argmax(row).map_or(f32::NEG_INFINITY, |r| row[r]),
        })
        .collect()
}

impl DatasetOutcomes {
    /// Fuses, as `fusion` says, and ranks every pair and all techniques of `input`.
    pub fn compute(input: &DatasetInput<'_>, fusion: Fusion) -> Result<Self, EvalError> {
        let rows = input.base.nrows();
        if rows != input.ground_truth.n_queries() {
            return Err(EvalError::QueryCount {
                rows,
                n_queries: input.ground_truth.n_queries(),
                path: input.ground_truth.path().display().to_string(),
            });
        }
        if input.candidates.is_empty() {
            return Err(EvalError::NoCandidates);
        }
        let splits = &input.splits;
        let end = splits.train.end.max(splits.val.end).max(splits.test.end);
        if end > rows {
            return Err(EvalError::SplitRange {
                dataset: input.name.clone(),
                end,
                n_queries: rows,
            });
        }
        if input.chosen.len() != rows {
            return Err(EvalError::ChoiceCount {
                dataset: input.name.clone(),
                chosen: input.chosen.len(),
                n_queries: rows,
            });
        }
        if input.confidence.len() != rows {
            return Err(EvalError::ChoiceCount {
                dataset: input.name.clone(),
                chosen: input.confidence.len(),
                n_queries: rows,
            });
        }
        if let Some(seed) = input.seed_choices.iter().find(|c| c.len() != rows) {
            return Err(EvalError::ChoiceCount {
                dataset: input.name.clone(),
                chosen: seed.len(),
                n_queries: rows,
            });
        }
        let mut every_choice = input
            .chosen
            .iter()
            .chain(input.seed_choices.iter().flatten());
        if let Some(&c) = every_choice.find(|&&c| c >= input.candidates.len()) {
            return Err(EvalError::ChoiceOutOfRange {
                dataset: input.name.clone(),
                chosen: c,
                n_candidates: input.candidates.len(),
            });
        }
        let mut shortlist: Option<ShortlistStats> = None;
        let mut fused = |matrices: &[ArrayView2<'_, f32>]| -> Result<Array2<f32>, EvalError> {
            let (matrix, stats) =
                fuse_matrices(matrices, fusion).map_err(|source| EvalError::Fusion {
                    dataset: input.name.clone(),
                    source,
                })?;
            if let Some(stats) = stats {
                let sum = shortlist.get_or_insert_with(ShortlistStats::default);
                sum.n_queries += stats.n_queries;
                sum.certified += stats.certified;
                sum.moved += stats.moved;
            }
            Ok(matrix)
        };
        let gt = input.ground_truth;
        let pairs = input
            .candidates
            .iter()
            .map(|c| Ok(outcomes(fused(&[input.base, *c])?.view(), gt)))
            .collect::<Result<Vec<_>, EvalError>>()?;
        let mut everything = vec![input.base];
        everything.extend(input.candidates.iter().copied());
        let all_fused = outcomes(fused(&everything)?.view(), gt);
        Ok(DatasetOutcomes {
            base: outcomes(input.base, gt),
            pairs,
            all_fused,
            shortlist,
        })
    }

    /// The pair the oracle takes for query `q`: the best rank of a correct reference, ties to
    /// the lower candidate index.
    pub fn oracle_choice(&self, q: usize) -> usize {
        (0..self.pairs.len())
            .min_by_key(|&c| (self.pairs[c][q].rank.unwrap_or(usize::MAX), c))
            .unwrap_or(0)
    }

    /// Recall@1 of pair `c` over `queries`, as a count of hits.
    fn pair_hits(&self, c: usize, queries: &[usize]) -> usize {
        queries.iter().filter(|&&q| self.pairs[c][q].hit(1)).count()
    }
}

/// The candidate with the most Recall@1 hits, ties to the lower index: the best pair of the
/// paper, over whichever queries `hits` counts; `None` without candidates.
pub fn best_pair(n_candidates: usize, hits: impl Fn(usize) -> usize) -> Option<usize> {
    (0..n_candidates).max_by_key(|&c| (hits(c), std::cmp::Reverse(c)))
}

/// One strategy's figures over a set of test queries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Which strategy.
    pub strategy: Strategy,
    /// Recall@N for each N of [`RECALL_AT`].
    pub recall: Vec<f64>,
    /// The bootstrap interval of Recall@1 (for the mean row, each dataset resampled within
    /// itself); `None` when a dataset of the row has no test query.
    pub recall_at_1_interval: Option<Interval>,
    /// VPR-Bench's AUC of the precision–recall curve and recall at 100 % precision of the
    /// top-1 retrievals; `None` when no query's top-1 is correct (the curve is undefined).
    pub pr: Option<PrSummary>,
}

/// The strategies ours is compared with, query by query, in every row.
pub const COMPARED: [Strategy; 4] = [
    Strategy::Base,
    Strategy::BestAveragePair,
    Strategy::BestDatasetPair,
    Strategy::AllFused,
];

/// Ours against another strategy on the same test queries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// The other strategy.
    pub against: Strategy,
    /// Ours' Recall@1 minus the other's, its paired-bootstrap interval and McNemar's exact test
    /// (for the mean row: the mean of the datasets' differences, resampled within each
    /// dataset, and the stratified sign-flip test of that mean, `stats::mean_paired_difference`).
    #[serde(flatten)]
    pub difference: PairedDifference,
}

impl Comparison {
    /// Whether the difference is significant at `alpha` (its p-value below it).
    pub fn significant(&self, alpha: f64) -> bool {
        self.difference.p_value < alpha
    }
}

/// What a row of Table II covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RowKind {
    /// One dataset's test split.
    Dataset(DatasetRole),
    /// The test splits of every combined dataset, pooled.
    Combined,
    /// The mean over the dataset rows (the combined row excluded), as the paper defines it.
    Mean,
}

/// One row of Table II.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The dataset's name, `combined` or `mean`.
    pub name: String,
    /// What the row covers.
    pub kind: RowKind,
    /// Test queries in the row (for the mean row, their total).
    pub test_queries: usize,
    /// The candidate the best dataset-specific pair uses (dataset rows only).
    pub dataset_pair: Option<String>,
    /// One cell per strategy, in [`TableTwo::strategies`] order.
    pub cells: Vec<Cell>,
    /// Ours against each strategy of [`COMPARED`], in that order; empty when a dataset of the
    /// row has no test query.
    pub comparisons: Vec<Comparison>,
    /// Ours' Recall@1 with each seed's model; `None` with one seed.
    pub ours_seeds: Option<SeedSpread>,
    /// The share of the row's test queries on which the gated selector fell back (for the mean
    /// row, the mean of the datasets'); `None` without the gate.
    pub abstention: Option<f64>,
}

/// Ours' Recall@1 over the classifiers trained with several seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedSpread {
    /// Recall@1 with each seed's model, the deployed one (ours' column) first.
    pub recall_at_1: Vec<f64>,
    /// Their mean.
    pub mean: f64,
    /// Their sample standard deviation.
    pub sd: f64,
}

impl SeedSpread {
    /// The spread of `values` (at least two).
    fn of(values: Vec<f64>) -> Option<SeedSpread> {
        let k = values.len();
        if k < 2 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / k as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (k - 1) as f64;
        Some(SeedSpread {
            mean,
            sd: var.sqrt(),
            recall_at_1: values,
        })
    }
}

/// The paper's §V-B count: training queries that only candidates outside the three ours
/// chooses most can localise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutsideTopThree {
    /// The (at most) three candidates ours chose most often over every test query, most chosen
    /// first, ties to the lower index.
    pub most_chosen: Vec<String>,
    /// Curated training queries of the combined datasets whose only localising pairs use other
    /// candidates.
    pub train_queries: usize,
    /// Curated training queries of the combined datasets.
    pub of: usize,
}

/// Which test queries a table counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TestQueries {
    /// Every test query; one no pair localises counts as a failure of every strategy (the
    /// toolkit's protocol reports this table first).
    #[default]
    All,
    /// The paper's curated test queries: those some pair localises (its Table II's
    /// denominators).
    Curated,
}

impl TestQueries {
    /// What a table of these queries is titled after.
    pub fn title(self) -> &'static str {
        match self {
            TestQueries::All => "all test queries",
            TestQueries::Curated => "curated test queries (some pair localises them)",
        }
    }
}

/// Table II over one choice of test queries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecallTable {
    /// Which test queries it counts.
    pub queries: TestQueries,
    /// Per dataset, then the combined row, then the mean row.
    pub rows: Vec<Row>,
}

/// Which candidate each strategy ran on each test query of one dataset: what the figures draw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QueryTrace {
    /// The dataset's name.
    pub dataset: String,
    /// The test queries' indices.
    pub queries: Vec<usize>,
    /// The candidate index ours chose for each.
    pub chosen: Vec<usize>,
    /// Whether ours localised each (Recall@1).
    pub ours: Vec<bool>,
    /// Whether the best average pair localised each.
    pub best_average_pair: Vec<bool>,
    /// The share of test queries for which ours chose each candidate.
    pub chosen_share: Vec<f64>,
}

/// Table II with the comparisons beside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TableTwo {
    /// The N of each recall column.
    pub recall_at: Vec<usize>,
    /// The candidates, in column order of the classifier.
    pub candidates: Vec<String>,
    /// The candidate of the best average pair.
    pub best_average_pair: String,
    /// The strategies of every row's cells, in order.
    pub strategies: Vec<Strategy>,
    /// The settings of every interval.
    pub bootstrap: BootstrapParams,
    /// The gated selector's calibration; `None` when it is off.
    pub gate: Option<Gate>,
    /// The paper's §V-B count.
    pub outside_top_three: OutsideTopThree,
    /// The tables over all and over the curated test queries, the one the protocol reports
    /// first first.
    pub tables: Vec<RecallTable>,
    /// Per dataset, what ours chose and how it fared on every test query.
    pub traces: Vec<QueryTrace>,
    /// The strategies again with sequence matching on top, on the sequential datasets; `None`
    /// when the experiment asks for none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<SequenceTable>,
    /// With a shortlist shorter than some dataset's references, the fusion and how its fused
    /// top-1s went on every dataset (see [`DatasetOutcomes::shortlist`]); absent otherwise, so
    /// that a shortlist of every reference, which is MPF, gives MPF's report byte for byte.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shortlist: Option<ShortlistSummary>,
}

/// How Table II's shortlist fusion went.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShortlistSummary {
    /// The fusion (`shortlist:K`).
    pub fusion: Fusion,
    /// Over every pair's and all fused's queries on every dataset.
    #[serde(flatten)]
    pub stats: ShortlistStats,
}

/// Table II's rows with sequence matching on top: each sequential dataset's test queries
/// matched as one stream, in order, after fusing as the strategy fuses (ours with the pair it
/// chose for each query), then the mean row over those datasets. Over all test queries (the
/// curation is defined by single frames).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceTable {
    /// The method and its parameters.
    pub params: vpr_sequence::SequenceParams,
    /// The strategies of every row's cells, in order.
    pub strategies: Vec<Strategy>,
    /// One row per sequential dataset, then `mean`.
    pub rows: Vec<Row>,
}

/// The strategies sequence matching runs on top of.
pub const SEQUENCE_STRATEGIES: [Strategy; 4] = [
    Strategy::Base,
    Strategy::BestAveragePair,
    Strategy::Ours,
    Strategy::AllFused,
];

impl TableTwo {
    /// The table over `queries`.
    pub fn table(&self, queries: TestQueries) -> Option<&RecallTable> {
        self.tables.iter().find(|t| t.queries == queries)
    }

    /// The rows over every test query (each dataset's, then combined and mean).
    pub fn all_rows(&self) -> &[Row] {
        self.table(TestQueries::All).map_or(&[], |t| &t.rows)
    }
}

/// How Table II is evaluated.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TableOptions {
    /// The bootstrap of every interval.
    pub bootstrap: BootstrapSpec,
    /// The test queries of the table reported first (the other follows).
    pub first: TestQueries,
    /// Whether to calibrate the gated selector and report its column.
    pub gate: bool,
    /// Sequence matching on top of the strategies, on the sequential datasets.
    pub sequence: Option<vpr_sequence::Sequence>,
    /// How the strategies fuse (not sequence matching, which needs every reference's score).
    pub fusion: Fusion,
}

/// One dataset's outcomes on one set of test queries: `strategies[s][i]` is the `s`-th
/// reported strategy's outcome on the `i`-th query, `seeds[k][i]` ours' with the `k`-th other
/// seed's model.
#[derive(Default)]
struct Columns {
    strategies: Vec<Vec<Outcome>>,
    seeds: Vec<Vec<Outcome>>,
    abstained: Vec<bool>,
}

/// Pools the columns of several datasets into one set of queries.
fn pool<'c>(
    parts: impl Iterator<Item = &'c Columns> + Clone,
    n_strategies: usize,
    n_seeds: usize,
) -> Columns {
    let gather = |pick: &dyn Fn(&Columns) -> &[Outcome]| -> Vec<Outcome> {
        parts
            .clone()
            .flat_map(|c| pick(c).iter().copied())
            .collect()
    };
    Columns {
        strategies: (0..n_strategies)
            .map(|s| gather(&|c| &c.strategies[s]))
            .collect(),
        seeds: (0..n_seeds).map(|k| gather(&|c| &c.seeds[k])).collect(),
        abstained: parts.flat_map(|c| c.abstained.iter().copied()).collect(),
    }
}

/// What the evaluation knows of one dataset once its pairs are chosen.
struct Evaluated<'i, 'm> {
    input: &'i DatasetInput<'m>,
    outcomes: DatasetOutcomes,
    /// The candidate of the best dataset-specific pair.
    specific: usize,
}

impl Evaluated<'_, '_> {
    /// The outcome of `strategy` on query `q`; the gate decides ours (gated).
    fn outcome(
        &self,
        strategy: Strategy,
        q: usize,
        average: usize,
        gate: Option<&Gate>,
    ) -> Outcome {
        let o = &self.outcomes;
        match strategy {
            Strategy::Base => o.base[q],
            Strategy::BestAveragePair => o.pairs[average][q],
            Strategy::BestDatasetPair => o.pairs[self.specific][q],
            Strategy::Ours => o.pairs[self.input.chosen[q]][q],
            Strategy::OursGated => match gate {
                Some(g) if g.abstains(self.input.confidence[q]) => match g.fallback {
                    Fallback::Base => o.base[q],
                    Fallback::BestAveragePair => o.pairs[average][q],
                },
                _ => o.pairs[self.input.chosen[q]][q],
            },
            Strategy::Oracle => o.pairs[o.oracle_choice(q)][q],
            Strategy::AllFused => o.all_fused[q],
        }
    }

    /// The columns of `strategies` (and of every other seed's ours) on `queries`.
    fn columns(
        &self,
        strategies: &[Strategy],
        queries: &[usize],
        average: usize,
        gate: Option<&Gate>,
    ) -> Columns {
        Columns {
            strategies: strategies
                .iter()
                .map(|&s| {
                    queries
                        .iter()
                        .map(|&q| self.outcome(s, q, average, gate))
                        .collect()
                })
                .collect(),
            seeds: self
                .input
                .seed_choices
                .iter()
                .map(|chosen| {
                    queries
                        .iter()
                        .map(|&q| self.outcomes.pairs[chosen[q]][q])
                        .collect()
                })
                .collect(),
            abstained: queries
                .iter()
                .map(|&q| gate.is_some_and(|g| g.abstains(self.input.confidence[q])))
                .collect(),
        }
    }

    /// The test queries some pair localises.
    fn curated(&self, test: &[usize]) -> Vec<usize> {
        test.iter()
            .copied()
            .filter(|&q| self.outcomes.pairs.iter().any(|pair| pair[q].hit(1)))
            .collect()
    }
}

/// Evaluates every strategy on every dataset's test split.
pub fn table_two(
    inputs: &[DatasetInput<'_>],
    candidates: &[String],
    options: &TableOptions,
) -> Result<TableTwo, EvalError> {
    let longest = RECALL_AT[RECALL_AT.len() - 1];
    if let Fusion::Shortlist { k } = options.fusion
        && k < longest
    {
        return Err(EvalError::ShortShortlist { k, longest });
    }
    let outcomes = inputs
        .iter()
        .map(|input| {
            if input.candidates.len() != candidates.len() {
                return Err(EvalError::CandidateCount {
                    dataset: input.name.clone(),
                    matrices: input.candidates.len(),
                    names: candidates.len(),
                });
            }
            DatasetOutcomes::compute(input, options.fusion)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let n_seeds = inputs.first().map_or(0, |i| i.seed_choices.len());
    if let Some(input) = inputs.iter().find(|i| i.seed_choices.len() != n_seeds) {
        return Err(EvalError::SeedCount {
            dataset: input.name.clone(),
            seeds: input.seed_choices.len(),
            expected: n_seeds,
        });
    }
    let n = candidates.len();
    let combined = |input: &DatasetInput<'_>| input.role == DatasetRole::Combined;
    let train = |input: &DatasetInput<'_>| -> Vec<usize> { input.splits.train.clone().collect() };
    let average = best_pair(n, |c| {
        inputs
            .iter()
            .zip(&outcomes)
            .filter(|(input, _)| combined(input))
            .map(|(input, o)| o.pair_hits(c, &train(input)))
            .sum()
    })
    .ok_or(EvalError::NoCandidates)?;
    let datasets: Vec<Evaluated<'_, '_>> = inputs
        .iter()
        .zip(outcomes)
        .map(|(input, outcomes)| {
            let own = train(input);
            let specific = if own.is_empty() {
                average
            } else {
                best_pair(n, |c| outcomes.pair_hits(c, &own)).unwrap_or(average)
            };
            Evaluated {
                input,
                outcomes,
                specific,
            }
        })
        .collect();

    let gate = options.gate.then(|| {
        let validation: Vec<GateQuery> = datasets
            .iter()
            .filter(|d| combined(d.input))
            .flat_map(|d| {
                d.input.splits.val.clone().map(move |q| GateQuery {
                    confidence: d.input.confidence[q],
                    ours: d.outcome(Strategy::Ours, q, average, None).hit(1),
                    base: d.outcomes.base[q].hit(1),
                    best_average_pair: d.outcomes.pairs[average][q].hit(1),
                })
            })
            .collect();
        calibrate(&validation)
    });
    let strategies: Vec<Strategy> = if options.gate {
        Strategy::ALL.to_vec()
    } else {
        Strategy::PAPER.to_vec()
    };

    let tests: Vec<Vec<usize>> = datasets
        .iter()
        .map(|d| d.input.splits.test.clone().collect())
        .collect();
    let traces = datasets
        .iter()
        .zip(&tests)
        .map(|(d, test)| trace(d, test, n, average))
        .collect::<Vec<_>>();
    let order = match options.first {
        TestQueries::All => [TestQueries::All, TestQueries::Curated],
        TestQueries::Curated => [TestQueries::Curated, TestQueries::All],
    };
    let tables = order
        .into_iter()
        .map(|queries| {
            let columns: Vec<Columns> = datasets
                .iter()
                .zip(&tests)
                .map(|(d, test)| {
                    let chosen = match queries {
                        TestQueries::All => test.clone(),
                        TestQueries::Curated => d.curated(test),
                    };
                    d.columns(&strategies, &chosen, average, gate.as_ref())
                })
                .collect();
            let mut rows: Vec<Row> = datasets
                .iter()
                .zip(&columns)
                .map(|(d, c)| {
                    let pair = Some(candidates[d.specific].clone());
                    row(
                        d.input.name.clone(),
                        RowKind::Dataset(d.input.role),
                        pair,
                        &strategies,
                        &[c],
                        gate.is_some(),
                        options.bootstrap,
                    )
                })
                .collect::<Result<_, _>>()?;
            let combined_columns = columns
                .iter()
                .zip(&datasets)
                .filter(|(_, d)| combined(d.input))
                .map(|(c, _)| c);
            let pooled = pool(combined_columns, strategies.len(), n_seeds);
            let all: Vec<&Columns> = columns.iter().collect();
            rows.push(row(
                "combined".into(),
                RowKind::Combined,
                None,
                &strategies,
                &[&pooled],
                gate.is_some(),
                options.bootstrap,
            )?);
            rows.push(row(
                "mean".into(),
                RowKind::Mean,
                None,
                &strategies,
                &all,
                gate.is_some(),
                options.bootstrap,
            )?);
            Ok(RecallTable { queries, rows })
        })
        .collect::<Result<_, EvalError>>()?;
    let outside_top_three = outside_top_three(&datasets, &traces, candidates);
    let sequence = match &options.sequence {
        Some(method) => sequence_table(&datasets, average, method, options.bootstrap)?,
        None => None,
    };
    let shortlist = datasets
        .iter()
        .filter_map(|d| d.outcomes.shortlist)
        .reduce(|a, b| ShortlistStats {
            n_queries: a.n_queries + b.n_queries,
            certified: a.certified + b.certified,
            moved: a.moved + b.moved,
        })
        .filter(|_| {
            let k = match options.fusion {
                Fusion::Shortlist { k } => k,
                Fusion::Mpf => usize::MAX,
            };
            inputs.iter().any(|i| k < i.base.ncols())
        })
        .map(|stats| ShortlistSummary {
            fusion: options.fusion,
            stats,
        });
    Ok(TableTwo {
        recall_at: RECALL_AT.to_vec(),
        candidates: candidates.to_vec(),
        best_average_pair: candidates[average].clone(),
        strategies,
        bootstrap: options.bootstrap.params(),
        gate,
        outside_top_three,
        tables,
        traces,
        sequence,
        shortlist,
    })
}

/// [`SequenceTable`] of the sequential datasets among `datasets`; `None` when none of them has
/// test queries.
fn sequence_table(
    datasets: &[Evaluated<'_, '_>],
    average: usize,
    method: &vpr_sequence::Sequence,
    bootstrap: BootstrapSpec,
) -> Result<Option<SequenceTable>, EvalError> {
    let strategies = SEQUENCE_STRATEGIES.to_vec();
    let columns = datasets
        .iter()
        .filter(|d| d.input.sequential && !d.input.splits.test.is_empty())
        .map(|d| Ok((d, sequence_columns(d.input, average, method)?)))
        .collect::<Result<Vec<_>, EvalError>>()?;
    if columns.is_empty() {
        return Ok(None);
    }
    let mut rows = columns
        .iter()
        .map(|(d, c)| {
            row(
                d.input.name.clone(),
                RowKind::Dataset(d.input.role),
                None,
                &strategies,
                &[c],
                false,
                bootstrap,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let all: Vec<&Columns> = columns.iter().map(|(_, c)| c).collect();
    rows.push(row(
        "mean".into(),
        RowKind::Mean,
        None,
        &strategies,
        &all,
        false,
        bootstrap,
    )?);
    // A sequence method's scores are not similarities (the HMM's top score is 0 by
    // construction), so the rows carry no precision–recall summary.
    for cell in rows.iter_mut().flat_map(|r| r.cells.iter_mut()) {
        cell.pr = None;
    }
    Ok(Some(SequenceTable {
        params: method.params(),
        strategies,
        rows,
    }))
}

/// The outcomes of [`SEQUENCE_STRATEGIES`] (and of ours with every other seed's choices) on
/// one dataset's test queries, each strategy's fused scores matched as one stream.
fn sequence_columns(
    input: &DatasetInput<'_>,
    average: usize,
    method: &vpr_sequence::Sequence,
) -> Result<Columns, EvalError> {
    let test = input.splits.test.clone();
    let window = |m| rows_of(m, test.clone());
    let fusion_error = |source| EvalError::Fusion {
        dataset: input.name.clone(),
        source,
    };
    let run = |scores: ArrayView2<'_, f32>| -> Result<Vec<Outcome>, EvalError> {
        let matches = method.run(scores).map_err(|source| EvalError::Sequence {
            dataset: input.name.clone(),
            source,
        })?;
        Ok(matches
            .scores
            .outer_iter()
            .zip(test.clone())
            .map(|(row, q)| Outcome {
                rank: rank_of_first_correct(row, input.ground_truth.correct(q)),
                top1_score: argmax(row).map_or(f32::NEG_INFINITY, |r| row[r]),
            })
            .collect())
    };
    // Per query, the base fused with the candidate `chosen` names.
    let chosen_pairs = |chosen: &[usize]| -> Result<Array2<f32>, EvalError> {
        let mut out = Array2::<f32>::zeros((test.len(), input.base.ncols()));
        for (i, q) in test.clone().enumerate() {
            let rows = [input.base.row(q), input.candidates[chosen[q]].row(q)];
            vpr_fusion::fuse_row_into(&rows, out.row_mut(i)).map_err(|t| {
                let technique = if t == 0 {
                    input.base
                } else {
                    input.candidates[chosen[q]]
                };
                fusion_error(vpr_fusion::FusionError::NonFinite {
                    technique: t,
                    query: q,
                    ref_idx: technique
                        .row(q)
                        .iter()
                        .position(|v| !v.is_finite())
                        .unwrap_or(0),
                })
            })?;
        }
        Ok(out)
    };
    let base_rows = window(input.base);
    let candidate_rows: Vec<ArrayView2<'_, f32>> =
        input.candidates.iter().map(|&c| window(c)).collect();
    let base = fuse(&[base_rows]).map_err(fusion_error)?;
    let pair = fuse(&[base_rows, candidate_rows[average]]).map_err(fusion_error)?;
    let mut everything = vec![base_rows];
    everything.extend(candidate_rows.iter().copied());
    let all = fuse(&everything).map_err(fusion_error)?;
    let strategies = vec![
        run(base.view())?,
        run(pair.view())?,
        run(chosen_pairs(&input.chosen)?.view())?,
        run(all.view())?,
    ];
    let seeds = input
        .seed_choices
        .iter()
        .map(|chosen| run(chosen_pairs(chosen)?.view()))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Columns {
        strategies,
        seeds,
        abstained: vec![false; test.len()],
    })
}

/// Rows `rows` of `m`, every column.
fn rows_of(m: ArrayView2<'_, f32>, rows: std::ops::Range<usize>) -> ArrayView2<'_, f32> {
    m.slice_move(ndarray::s![rows, ..])
}

/// What ours chose on each test query of one dataset and whether it and the best average pair
/// localised it.
fn trace(d: &Evaluated<'_, '_>, test: &[usize], n_candidates: usize, average: usize) -> QueryTrace {
    let chosen: Vec<usize> = test.iter().map(|&q| d.input.chosen[q]).collect();
    let hit = |s: Strategy| -> Vec<bool> {
        test.iter()
            .map(|&q| d.outcome(s, q, average, None).hit(1))
            .collect()
    };
    QueryTrace {
        dataset: d.input.name.clone(),
        chosen_share: (0..n_candidates)
            .map(|c| share(chosen.iter().filter(|&&x| x == c).count(), chosen.len()))
            .collect(),
        chosen,
        ours: hit(Strategy::Ours),
        best_average_pair: hit(Strategy::BestAveragePair),
        queries: test.to_vec(),
    }
}

/// The paper's §V-B count over the combined datasets' curated training queries.
fn outside_top_three(
    datasets: &[Evaluated<'_, '_>],
    traces: &[QueryTrace],
    candidates: &[String],
) -> OutsideTopThree {
    let mut counts = vec![0usize; candidates.len()];
    for c in traces.iter().flat_map(|t| &t.chosen) {
        counts[*c] += 1;
    }
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by_key(|&c| (std::cmp::Reverse(counts[c]), c));
    order.truncate(3);
    let (mut only_outside, mut of) = (0, 0);
    for d in datasets
        .iter()
        .filter(|d| d.input.role == DatasetRole::Combined)
    {
        for q in d.input.splits.train.clone() {
            let localising = |c: usize| d.outcomes.pairs[c][q].hit(1);
            if (0..candidates.len()).any(localising) {
                of += 1;
                if !order.iter().any(|&c| localising(c)) {
                    only_outside += 1;
                }
            }
        }
    }
    OutsideTopThree {
        most_chosen: order.iter().map(|&c| candidates[c].clone()).collect(),
        train_queries: only_outside,
        of,
    }
}

/// Whether each outcome is a Recall@1 hit.
fn hits(outcomes: &[Outcome]) -> Vec<bool> {
    outcomes.iter().map(|o| o.hit(1)).collect()
}

/// `count / total`, or 0 for an empty total.
fn share(count: usize, total: usize) -> f64 {
    if total == 0 {
        0.0
    } else {
        count as f64 / total as f64
    }
}

/// A row over one or more strata (datasets): every figure is the mean over strata of the
/// stratum's figure (a dataset row and the pooled row are one stratum), as the paper's mean row
/// is the mean of the dataset rows. A stratum without queries (a dataset no pair localises any
/// test query of, in the curated table) has no figures and is left out; a row with none at all
/// shows 0 and has no intervals or comparisons. Precision–recall summaries are averaged over
/// the strata where they are defined.
fn row(
    name: String,
    kind: RowKind,
    dataset_pair: Option<String>,
    strategies: &[Strategy],
    strata: &[&Columns],
    gated: bool,
    bootstrap: BootstrapSpec,
) -> Result<Row, EvalError> {
    let strata: Vec<&Columns> = strata
        .iter()
        .copied()
        .filter(|c| c.strategies.first().is_some_and(|s| !s.is_empty()))
        .collect();
    let k = strata.len().max(1) as f64;
    let mean = |f: &dyn Fn(&Columns) -> f64| strata.iter().map(|c| f(c)).sum::<f64>() / k;
    let recall = |outcomes: &[Outcome], n: usize| {
        share(outcomes.iter().filter(|o| o.hit(n)).count(), outcomes.len())
    };
    let hit_columns: Vec<Vec<Vec<bool>>> = strata
        .iter()
        .map(|c| c.strategies.iter().map(|o| hits(o)).collect())
        .collect();
    let hits_of =
        |s: usize| -> Vec<&[bool]> { hit_columns.iter().map(|c| c[s].as_slice()).collect() };
    let cells = strategies
        .par_iter()
        .enumerate()
        .map(|(s, &strategy)| Cell {
            strategy,
            recall: RECALL_AT
                .iter()
                .map(|&n| mean(&|c| recall(&c.strategies[s], n)))
                .collect(),
            recall_at_1_interval: mean_hit_rate_interval(&hits_of(s), bootstrap).ok(),
            pr: mean_pr(strata.iter().map(|c| pr_of(&c.strategies[s]))),
        })
        .collect();
    let position = |s: Strategy| strategies.iter().position(|&x| x == s);
    let comparisons = match position(Strategy::Ours) {
        Some(_) if strata.is_empty() => Vec::new(),
        Some(ours) => COMPARED
            .par_iter()
            .filter_map(|&against| position(against).map(|other| (against, other)))
            .map(|(against, other)| {
                let pairs: Vec<(&[bool], &[bool])> =
                    hits_of(ours).into_iter().zip(hits_of(other)).collect();
                Ok(Comparison {
                    against,
                    difference: mean_paired_difference(&pairs, bootstrap)?,
                })
            })
            .collect::<Result<Vec<_>, EvalError>>()?,
        None => Vec::new(),
    };
    let n_seeds = strata.first().map_or(0, |c| c.seeds.len());
    let ours_seeds = position(Strategy::Ours).and_then(|ours| {
        let deployed = mean(&|c| recall(&c.strategies[ours], 1));
        let others = (0..n_seeds).map(|j| mean(&|c| recall(&c.seeds[j], 1)));
        SeedSpread::of(std::iter::once(deployed).chain(others).collect())
    });
    let abstention = gated.then(|| {
        mean(&|c| {
            share(
                c.abstained.iter().filter(|&&a| a).count(),
                c.abstained.len(),
            )
        })
    });
    Ok(Row {
        name,
        kind,
        test_queries: strata
            .iter()
            .map(|c| c.strategies.first().map_or(0, Vec::len))
            .sum(),
        dataset_pair,
        cells,
        comparisons,
        ours_seeds,
        abstention,
    })
}

/// The precision–recall summary of top-1 outcomes, `None` when it is undefined.
fn pr_of(outcomes: &[Outcome]) -> Option<PrSummary> {
    let scores: Vec<f32> = outcomes.iter().map(|o| o.top1_score).collect();
    let correct: Vec<bool> = outcomes.iter().map(|o| o.hit(1)).collect();
    let has_match: Vec<bool> = outcomes.iter().map(|o| o.rank.is_some()).collect();
    pr_summary(&scores, &correct, &has_match).ok()
}

/// The mean of the summaries, over those that are defined.
fn mean_pr(summaries: impl Iterator<Item = Option<PrSummary>>) -> Option<PrSummary> {
    let defined: Vec<PrSummary> = summaries.flatten().collect();
    let k = defined.len() as f64;
    (k > 0.0).then(|| PrSummary {
        auc: defined.iter().map(|p| p.auc).sum::<f64>() / k,
        recall_at_full_precision: defined
            .iter()
            .map(|p| p.recall_at_full_precision)
            .sum::<f64>()
            / k,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    fn splits(train: usize, val: usize, n: usize) -> Splits {
        Splits {
            train: 0..train,
            val: train..train + val,
            test: train + val..n,
        }
    }

    /// A route of `n` places traversed twice: every matrix scores the right reference 1 and
    /// noise below it, except that `wrong` queries put a decoy higher (different decoys for
    /// the base and the candidates, so no single frame recovers them).
    fn route(n: usize, wrong: &[usize], decoy: usize, seed: u64) -> Array2<f32> {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        Array2::from_shape_fn((n, n), |(q, r)| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let noise = (state % 1000) as f32 / 2000.0;
            if wrong.contains(&q) && r == (q + decoy) % n {
                1.5
            } else if r == q {
                1.0
            } else {
                noise
            }
        })
    }

    #[test]
    fn sequence_rows_match_each_strategys_fusion_as_a_stream() {
        let n = 60;
        let gt = GroundTruth::from_rows("gt", (0..n).map(|q| vec![q]).collect());
        let wrong: Vec<usize> = (20..60).step_by(3).collect();
        let base = route(n, &wrong, 17, 1);
        let candidates = [route(n, &wrong, 29, 2), route(n, &wrong, 41, 3)];
        let input = |name: &str, sequential: bool| DatasetInput {
            name: name.into(),
            role: DatasetRole::Combined,
            base: base.view(),
            candidates: candidates.iter().map(|c| c.view()).collect(),
            ground_truth: &gt,
            splits: splits(20, 0, n),
            chosen: (0..n).map(|q| q % 2).collect(),
            confidence: vec![0.9; n],
            seed_choices: vec![vec![1; n]],
            sequential,
        };
        let names = vec!["a".to_string(), "b".to_string()];
        let hmm = vpr_sequence::SequenceParams::Hmm(Default::default());
        let options = TableOptions {
            sequence: Some(hmm.validate().unwrap()),
            ..TableOptions::default()
        };
        let inputs = [input("route", true), input("shuffled", false)];
        let table = table_two(&inputs, &names, &options).unwrap();
        let sequence = table.sequence.as_ref().unwrap();
        assert_eq!(sequence.params, hmm);
        assert_eq!(sequence.strategies, SEQUENCE_STRATEGIES);
        // The sequential dataset and the mean; the other dataset has no sequence row.
        let names: Vec<&str> = sequence.rows.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["route", "mean"]);
        let row = &sequence.rows[0];
        assert_eq!(row.test_queries, 40);
        // The base frame by frame misses the 14 decoyed test queries; the HMM, stepping one
        // or two references a query, recovers every query under every strategy.
        let base_frames = &table.all_rows()[0].cells[0];
        assert_eq!(base_frames.strategy, Strategy::Base);
        assert_eq!(base_frames.recall[0], 26.0 / 40.0);
        for cell in &row.cells {
            assert_eq!(cell.recall[0], 1.0, "{:?}", cell.strategy);
            let i = cell.recall_at_1_interval.unwrap();
            assert!(i.low <= 1.0 && 1.0 <= i.high);
        }
        let against: Vec<Strategy> = row.comparisons.iter().map(|c| c.against).collect();
        assert_eq!(
            against,
            [
                Strategy::Base,
                Strategy::BestAveragePair,
                Strategy::AllFused
            ]
        );
        assert!(
            row.comparisons
                .iter()
                .all(|c| c.difference.difference == 0.0)
        );
        // Ours with the other seed's choices is decoded too.
        assert_eq!(row.ours_seeds.as_ref().unwrap().recall_at_1, vec![1.0, 1.0]);
        assert_eq!(sequence.rows[1].cells, row.cells);
        // Without a sequence method there is no table, and report.json has no field for it.
        let plain =
            table_two(&inputs, &["a".into(), "b".into()], &TableOptions::default()).unwrap();
        assert!(plain.sequence.is_none());
        assert!(!serde_json::to_string(&plain).unwrap().contains("sequence"));
    }

    #[test]
    fn strategies_pick_their_pairs_and_rows_add_up() {
        // Four queries, three refs, ground truth: query q matches ref q % 3; query 3 has none.
        let gt = GroundTruth::from_rows("gt", vec![vec![0], vec![1], vec![2], vec![]]);
        // The base gets queries 0 and 2 right. Candidate 0 rescues query 1 when fused;
        // candidate 1 breaks query 0 and rescues nothing.
        let base = array![
            [0.9f32, 0.1, 0.0],
            [0.8, 0.5, 0.0],
            [0.0, 0.1, 0.9],
            [0.5, 0.4, 0.1]
        ];
        let good = array![
            [1.0f32, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, 1.0]
        ];
        let bad = array![
            [0.0f32, 1.0, 0.9],
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0]
        ];
        let input = DatasetInput {
            name: "d".into(),
            role: DatasetRole::Combined,
            base: base.view(),
            candidates: vec![good.view(), bad.view()],
            ground_truth: &gt,
            // Train on queries 0 and 1, test on 2 and 3.
            splits: splits(2, 0, 4),
            // Ours picks the bad candidate for query 2 (still right) and the good one for 3.
            chosen: vec![0, 0, 1, 0],
            confidence: vec![0.9; 4],
            seed_choices: Vec::new(),
            sequential: false,
        };
        let names = vec!["good".to_string(), "bad".to_string()];
        let table = table_two(&[input], &names, &TableOptions::default()).unwrap();
        assert_eq!(table.best_average_pair, "good");
        let rows = table.all_rows();
        let row = &rows[0];
        assert_eq!(row.dataset_pair.as_deref(), Some("good"));
        assert_eq!(row.test_queries, 2);
        // Query 3 has no true match, so every strategy is at most 1/2.
        for cell in &row.cells {
            assert_eq!(cell.recall[0], 0.5, "{:?}", cell.strategy);
        }
        assert_eq!(rows[1].kind, RowKind::Combined);
        assert_eq!(rows[1].cells, row.cells);
        assert_eq!(rows[2].kind, RowKind::Mean);
        // Query 3 has no true match: the curated table keeps query 2 alone, which all localise.
        let curated = &table.table(TestQueries::Curated).unwrap().rows;
        assert_eq!(curated[0].test_queries, 1);
        for cell in &curated[0].cells {
            assert_eq!(cell.recall[0], 1.0);
            assert_eq!(
                cell.recall_at_1_interval,
                Some(Interval {
                    low: 1.0,
                    high: 1.0
                })
            );
        }
        // Ours and every other strategy hit and miss the same queries.
        assert_eq!(row.comparisons.len(), COMPARED.len());
        for c in &row.comparisons {
            assert_eq!(c.difference.difference, 0.0);
            assert_eq!((c.difference.only_a, c.difference.only_b), (0, 0));
            assert_eq!(c.difference.p_value, 1.0);
        }
        assert_eq!(table.traces[0].chosen, vec![1, 0]);
        assert_eq!(table.traces[0].chosen_share, vec![0.5, 0.5]);
        assert_eq!(table.traces[0].ours, vec![true, false]);
    }

    /// A dataset of `n` queries and references whose matrices are seeded noise around a
    /// diagonal, the first half of the queries training ones.
    fn noisy(seed: u64, n: usize, n_candidates: usize) -> (Array2<f32>, Vec<Array2<f32>>) {
        let mut state = seed;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut matrix = |signal: f32| {
            Array2::from_shape_fn((n, n), |(q, r)| next() + if q == r { signal } else { 0.0 })
        };
        let base = matrix(0.3);
        let candidates = (0..n_candidates).map(|c| matrix(0.2 * c as f32)).collect();
        (base, candidates)
    }

    #[test]
    fn intervals_hold_their_estimates_and_the_mean_row_averages_the_datasets() {
        let sizes = [30, 45, 60];
        let data: Vec<_> = sizes
            .iter()
            .enumerate()
            .map(|(i, &n)| {
                let gt = GroundTruth::from_rows("gt", (0..n).map(|q| vec![q]).collect());
                (noisy(i as u64 + 1, n, 3), gt)
            })
            .collect();
        let inputs: Vec<DatasetInput<'_>> = data
            .iter()
            .enumerate()
            .map(|(i, ((base, candidates), gt))| {
                let n = gt.n_queries();
                DatasetInput {
                    name: format!("d{i}"),
                    role: if i < 2 {
                        DatasetRole::Combined
                    } else {
                        DatasetRole::Unseen
                    },
                    base: base.view(),
                    candidates: candidates.iter().map(|c| c.view()).collect(),
                    ground_truth: gt,
                    splits: if i < 2 {
                        splits(n / 2, 0, n)
                    } else {
                        Splits::test_only(n)
                    },
                    chosen: (0..n).map(|q| q % 3).collect(),
                    confidence: (0..n).map(|q| (q % 7) as f32 / 7.0).collect(),
                    seed_choices: vec![(0..n).map(|q| (q + 1) % 3).collect()],
                    sequential: false,
                }
            })
            .collect();
        let names: Vec<String> = (0..3).map(|c| format!("c{c}")).collect();
        let options = TableOptions {
            first: TestQueries::Curated,
            gate: true,
            ..TableOptions::default()
        };
        let table = table_two(&inputs, &names, &options).unwrap();
        assert_eq!(table.tables[0].queries, TestQueries::Curated);
        for t in &table.tables {
            let (datasets, rest) = t.rows.split_at(3);
            let mean = &rest[1];
            for row in &t.rows {
                for cell in &row.cells {
                    let i = cell.recall_at_1_interval.unwrap();
                    assert!(
                        i.contains(cell.recall[0]),
                        "{} {:?}",
                        row.name,
                        cell.strategy
                    );
                }
                for c in &row.comparisons {
                    assert!(c.difference.interval.contains(c.difference.difference));
                }
            }
            for (k, against) in COMPARED.iter().enumerate() {
                assert_eq!(mean.comparisons[k].against, *against);
                let mean_of_rows = datasets
                    .iter()
                    .map(|r| r.comparisons[k].difference.difference)
                    .sum::<f64>()
                    / 3.0;
                assert!((mean.comparisons[k].difference.difference - mean_of_rows).abs() < 1e-12);
                let pooled: usize = datasets
                    .iter()
                    .map(|r| r.comparisons[k].difference.only_a)
                    .sum();
                assert_eq!(mean.comparisons[k].difference.only_a, pooled);
            }
        }
        // The oracle localises every curated query, and the curated rows are a subset.
        let curated = &table.tables[0].rows;
        let all = table.all_rows();
        for (c, a) in curated.iter().zip(all) {
            let oracle = table.strategies.iter().position(|&s| s == Strategy::Oracle);
            assert_eq!(c.cells[oracle.unwrap()].recall[0], 1.0);
            assert!(c.test_queries <= a.test_queries);
        }
        // Same inputs, same bytes.
        let again = table_two(&inputs, &names, &options).unwrap();
        assert_eq!(
            serde_json::to_string(&again).unwrap(),
            serde_json::to_string(&table).unwrap()
        );
        // A shortlist of every reference gives MPF's table, byte for byte, with every fused
        // top-1 (each pair's and all fused's, on every dataset) certified.
        let n_refs = inputs.iter().map(|i| i.base.ncols()).max().unwrap();
        let whole = TableOptions {
            fusion: Fusion::Shortlist { k: n_refs },
            ..options.clone()
        };
        let short = table_two(&inputs, &names, &whole).unwrap();
        assert_eq!(
            serde_json::to_string(&short).unwrap(),
            serde_json::to_string(&table).unwrap()
        );
        let fused: usize = inputs
            .iter()
            .map(|i| i.base.nrows() * (i.candidates.len() + 1))
            .sum();
        // It is MPF: nothing of the shortlist is recorded.
        assert_eq!((short.shortlist, table.shortlist), (None, None));
        // Shorter, it is recorded, with every fused query counted; shorter than Recall@20,
        // refused.
        let k = n_refs - 1;
        let shorter = TableOptions {
            fusion: Fusion::Shortlist { k },
            ..options.clone()
        };
        let summary = table_two(&inputs, &names, &shorter)
            .unwrap()
            .shortlist
            .unwrap();
        assert_eq!(summary.fusion, Fusion::Shortlist { k });
        assert_eq!(summary.stats.n_queries, fused);
        let too_short = TableOptions {
            fusion: Fusion::Shortlist { k: 19 },
            ..options.clone()
        };
        assert!(matches!(
            table_two(&inputs, &names, &too_short),
            Err(EvalError::ShortShortlist { k: 19, longest: 20 })
        ));
    }

    #[test]
    fn the_oracle_takes_the_best_ranked_pair() {
        let gt = GroundTruth::from_rows("gt", vec![vec![1]]);
        let base = array![[1.0f32, 0.5, 0.0]];
        // Fused with base: candidate 0 gives [1, 1.5, 1] → ref 1 first;
        // candidate 1 gives [2, 0.5, 0] → ref 1 second.
        let c0 = array![[0.0f32, 1.0, 1.0]];
        let c1 = array![[1.0f32, 0.0, 0.0]];
        let input = DatasetInput {
            name: "d".into(),
            role: DatasetRole::Unseen,
            base: base.view(),
            candidates: vec![c1.view(), c0.view()],
            ground_truth: &gt,
            splits: Splits::test_only(1),
            chosen: vec![0],
            confidence: vec![0.9],
            seed_choices: Vec::new(),
            sequential: false,
        };
        let o = DatasetOutcomes::compute(&input, Fusion::Mpf).unwrap();
        assert_eq!(o.pairs[0][0].rank, Some(1));
        assert_eq!(o.pairs[1][0].rank, Some(0));
        assert_eq!(o.oracle_choice(0), 1);
        assert_eq!(o.pairs[1][0].top1_score, 1.5);
    }

    #[test]
    fn inconsistent_inputs_are_errors() {
        let gt = GroundTruth::from_rows("gt.npy", vec![vec![0], vec![0]]);
        let m = array![[1.0f32, 0.0], [0.0, 1.0]];
        let mut input = DatasetInput {
            name: "d".into(),
            role: DatasetRole::Unseen,
            base: m.view(),
            candidates: vec![m.view()],
            ground_truth: &gt,
            splits: Splits::test_only(2),
            chosen: vec![0],
            confidence: vec![0.9],
            seed_choices: Vec::new(),
            sequential: false,
        };
        let names = vec!["c".to_string()];
        assert_eq!(
            table_two(&[input.clone()], &names, &TableOptions::default())
                .unwrap_err()
                .to_string(),
            "dataset d: 1 choices for 2 queries"
        );
        input.chosen = vec![0, 3];
        input.confidence = vec![0.9, 0.9];
        assert_eq!(
            table_two(&[input.clone()], &names, &TableOptions::default())
                .unwrap_err()
                .to_string(),
            "dataset d: choice 3 but only 1 candidates"
        );
        input.chosen = vec![0, 0];
        // Another seed's model chose a candidate that does not exist.
        input.seed_choices = vec![vec![0, 1]];
        assert_eq!(
            table_two(&[input.clone()], &names, &TableOptions::default())
                .unwrap_err()
                .to_string(),
            "dataset d: choice 1 but only 1 candidates"
        );
        input.seed_choices = Vec::new();
        // Splits past the last query are refused, not indexed.
        let mut past = input.clone();
        past.splits = Splits::test_only(3);
        assert_eq!(
            table_two(&[past], &names, &TableOptions::default())
                .unwrap_err()
                .to_string(),
            "dataset d: splits reach query 3 but there are 2"
        );
        assert_eq!(
            table_two(&[input], &[], &TableOptions::default())
                .unwrap_err()
                .to_string(),
            "dataset d: 1 candidate matrices for 0 candidate names"
        );
    }
}
