//! Precision–recall metrics against reference values from VPR-Bench's Python logic and
//! scikit-learn (`tests/fixtures/pr/generate.py`), on synthetic cases and on NetVLAD's
//! precomputed matches on SPEDTEST.

use std::path::PathBuf;

use serde::Deserialize;
use vpr_data::testing::shared_dir;
use vpr_data::{GroundTruth, read_precomputed};
use vpr_eval::{pr_summary, precision_recall_curve};

/// The generator's output, `tests/fixtures/pr/cases.json`.
#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
    real: Real,
}

/// One synthetic case and scikit-learn's curve for it.
#[derive(Deserialize)]
struct Case {
    name: String,
    scores: Vec<f64>,
    correct: Vec<bool>,
    has_match: Vec<bool>,
    auc: f64,
    recall_at_full_precision: f64,
    extended_precision: f64,
    recall: Vec<f64>,
    precision: Vec<f64>,
    thresholds: Vec<f64>,
}

/// The values VPR-Bench's logic gives on one technique and dataset.
#[derive(Deserialize)]
struct Real {
    technique: String,
    dataset: String,
    queries: usize,
    auc: f64,
    recall_at_full_precision: f64,
    extended_precision: f64,
}

fn fixture() -> Fixture {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/pr/cases.json");
    let text = std::fs::read_to_string(&path).expect("the fixture is committed");
    serde_json::from_str(&text).expect("the fixture parses")
}

#[test]
fn synthetic_cases_match_scikit_learn_and_vpr_bench() {
    let fixture = fixture();
    assert!(fixture.cases.len() >= 8);
    for case in &fixture.cases {
        // The generator's scores are float32 values, so the cast is exact.
        let scores: Vec<f32> = case.scores.iter().map(|&s| s as f32).collect();
        let curve = precision_recall_curve(&scores, &case.correct, &case.has_match).unwrap();
        let name = &case.name;
        assert_eq!(curve.points.len(), case.recall.len(), "{name}");
        for (i, p) in curve.points.iter().enumerate() {
            assert!(
                (p.recall - case.recall[i]).abs() <= 1e-9,
                "{name}: recall {i}"
            );
            assert!(
                (p.precision - case.precision[i]).abs() <= 1e-9,
                "{name}: precision {i}"
            );
        }
        // scikit-learn hands back the thresholds as float64 a rounding away from the float32
        // scores, so they are compared as float32.
        let thresholds: Vec<f32> = case.thresholds.iter().map(|&t| t as f32).collect();
        assert_eq!(curve.thresholds, thresholds, "{name}");
        let s = pr_summary(&scores, &case.correct, &case.has_match).unwrap();
        assert!(
            (s.auc - case.auc).abs() <= 1e-9,
            "{name}: auc {} vs {}",
            s.auc,
            case.auc
        );
        assert!(
            (s.recall_at_full_precision - case.recall_at_full_precision).abs() <= 1e-9,
            "{name}: recall at full precision {} vs {}",
            s.recall_at_full_precision,
            case.recall_at_full_precision
        );
        assert!(
            (curve.extended_precision() - case.extended_precision).abs() <= 1e-9,
            "{name}: extended precision {} vs {}",
            curve.extended_precision(),
            case.extended_precision
        );
    }
}

#[test]
fn netvlad_on_spedtest_matches_vpr_bench() {
    let Some(shared) = shared_dir() else { return };
    let real = fixture().real;
    let root = shared.join("vpr-bench");
    let pre = read_precomputed(&root.join(format!(
        "precomputed_matches/{}/{}/precomputed_data_corrected.npy",
        real.dataset, real.technique
    )))
    .unwrap();
    let gt = GroundTruth::read(&root.join(format!(
        "ground-truth/{}/ground_truth_new.npy",
        real.dataset
    )))
    .unwrap();
    assert_eq!(pre.retrieved.len(), real.queries);
    // As VPR-Bench's `compute_matches`: the stored retrieval is correct if the ground truth holds it.
    let correct: Vec<bool> = pre
        .retrieved
        .iter()
        .enumerate()
        .map(|(q, &r)| usize::try_from(r).is_ok_and(|r| gt.is_correct(q, r)))
        .collect();
    let has_match: Vec<bool> = (0..real.queries)
        .map(|q| !gt.correct(q).is_empty())
        .collect();
    let s = pr_summary(&pre.best_scores, &correct, &has_match).unwrap();
    let curve = precision_recall_curve(&pre.best_scores, &correct, &has_match).unwrap();
    assert!((curve.extended_precision() - real.extended_precision).abs() <= 1e-9);
    assert!(
        (s.auc - real.auc).abs() <= 1e-9,
        "auc {} vs {}",
        s.auc,
        real.auc
    );
    assert!((s.auc - 0.818_457).abs() < 1e-6);
    assert!(
        (s.recall_at_full_precision - real.recall_at_full_precision).abs() <= 1e-9,
        "recall at full precision {} vs {}",
        s.recall_at_full_precision,
        real.recall_at_full_precision
    );
}
