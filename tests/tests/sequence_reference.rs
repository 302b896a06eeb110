//! `vpr-sequence` against the plain numpy SeqSLAM and HMM of
//! `tests/fixtures/sequence/generate.py` on nordland-trimmed's HOG matrix (`hog-128`), computed
//! here by the real `vpr similarity`: the same contrast-enhanced differences, sequence scores and
//! matches, and the same Viterbi path; then `vpr sequence` on it, and its errors.

use std::fs;
use std::path::Path;

use ndarray::Ix2;
use serde_json::Value;
use sha2::{Digest, Sha256};
use vpr_sequence::hmm::HmmParams;
use vpr_sequence::seqslam::SeqSlamParams;
use vpr_tests::{run_vpr, shared_dir};

/// Relative closeness of two figures that serde_json may have parsed an ulp apart.
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn seqslam_and_the_hmm_equal_the_numpy_reference_on_nordland_hog() {
    let Some(shared) = shared_dir() else { return };
    let fixture: Value = serde_json::from_slice(
        &fs::read(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/sequence/nordland_hog.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dataset = shared.join("datasets/nordland-trimmed");
    run_vpr(
        &[
            "--quiet",
            "similarity",
            "--dataset",
            dataset.to_str().unwrap(),
            "--technique",
            "hog-128",
            "--out",
            "hog.npy",
        ],
        tmp.path(),
    );
    let bytes = fs::read(tmp.path().join("hog.npy")).unwrap();
    assert_eq!(
        hex(&Sha256::digest(&bytes)),
        fixture["input_sha256"].as_str().unwrap(),
        "nordland-trimmed's HOG matrix changed: run tests/fixtures/sequence/generate.py again"
    );
    let s = vpr_data::npy::read_array::<f32, Ix2>(&tmp.path().join("hog.npy")).unwrap();

    let reference = &fixture["seqslam"];
    let spec = SeqSlamParams::default().validate().unwrap();
    let enhanced: Vec<Vec<f64>> = s
        .outer_iter()
        .map(|row| spec.enhance(&row.iter().map(|&v| f64::from(v)).collect::<Vec<_>>()))
        .collect();
    for (q, (row, sum)) in enhanced
        .iter()
        .zip(reference["enhanced_row_sums"].as_array().unwrap())
        .enumerate()
    {
        assert!(close(row.iter().sum(), sum.as_f64().unwrap()), "query {q}");
    }
    for sample in reference["enhanced_samples"].as_array().unwrap() {
        let (q, r) = (
            sample[0].as_u64().unwrap() as usize,
            sample[1].as_u64().unwrap() as usize,
        );
        assert!(
            close(enhanced[q][r], sample[2].as_f64().unwrap()),
            "({q}, {r})"
        );
    }
    let matches = spec.run(s.view()).unwrap();
    let expected: Vec<usize> = reference["matched"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(matches.matched, expected);
    // Scores are kept as f32: minus the sequence score, rounded.
    let f32_close = |got: f32, want: f64| {
        let want = -want as f32;
        got == want || (want.is_infinite() && got == f32::NEG_INFINITY)
    };
    for sample in reference["score_samples"].as_array().unwrap() {
        let (q, r) = (
            sample[0].as_u64().unwrap() as usize,
            sample[1].as_u64().unwrap() as usize,
        );
        // null: the line leaves the references (+inf).
        let want = sample[2].as_f64().unwrap_or(f64::INFINITY);
        assert!(f32_close(matches.scores[[q, r]], want), "({q}, {r})");
    }
    for (q, best) in reference["best"].as_array().unwrap().iter().enumerate() {
        let top = matches
            .scores
            .row(q)
            .iter()
            .copied()
            .fold(f32::NEG_INFINITY, f32::max);
        assert!(f32_close(top, best.as_f64().unwrap()), "query {q}");
    }

    let observations = vpr_fusion::fuse(&[s.view()]).unwrap();
    let hmm = HmmParams {
        step_min: 0,
        ..HmmParams::default()
    }
    .validate()
    .unwrap()
    .run(observations.view())
    .unwrap();
    let path: Vec<usize> = fixture["hmm"]["path"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(hmm.matched, path);

    // `vpr sequence` prints the Recall@1 of those matches, beside the single-frame one.
    let ds = vpr_data::Dataset::open(&dataset).unwrap();
    let recall_1 = |matched: &[usize]| {
        let hits = matched
            .iter()
            .enumerate()
            .filter(|&(q, c)| ds.ground_truth().correct(q).contains(c))
            .count();
        hits as f64 / matched.len() as f64
    };
    let printed = |extra: &[&str]| -> Value {
        let dataset = dataset.to_str().unwrap();
        let args = [
            "sequence",
            "--dataset",
            dataset,
            "--similarity",
            "hog.npy",
            "--json",
        ];
        let out = run_vpr(&[&args[..], extra].concat(), tmp.path());
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let seqslam = printed(&["--method", "seqslam"]);
    assert!(
        (seqslam["sequence"]["recall@1"].as_f64().unwrap() - recall_1(&expected)).abs() < 1e-12
    );
    // The reference decodes with steps 0..=2 (the default is 1..=2).
    let hmm_printed = printed(&["--method", "hmm", "--set", "step_min=0"]);
    assert!(
        (hmm_printed["sequence"]["recall@1"].as_f64().unwrap() - recall_1(&path)).abs() < 1e-12
    );
    let single: Vec<usize> = s
        .outer_iter()
        .map(|r| vpr_fusion::argmax(r).unwrap())
        .collect();
    assert!(
        (seqslam["single_frame"]["recall@1"].as_f64().unwrap() - recall_1(&single)).abs() < 1e-12
    );
    // On this route both lift Recall@1 far above single frames.
    assert!(
        recall_1(&expected) > recall_1(&single) + 0.2 && recall_1(&path) > recall_1(&single) + 0.2
    );
    assert_eq!(seqslam["params"]["frames"], 11);

    // Bad input names what is wrong.
    let fails = |args: &[&str]| {
        let out = vpr_tests::vpr_command(args, tmp.path()).output().unwrap();
        assert!(!out.status.success(), "{args:?}");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let base = [
        "sequence",
        "--dataset",
        dataset.to_str().unwrap(),
        "--similarity",
        "hog.npy",
    ];
    let err = fails(&[&base[..], &["--method", "seqslam", "--set", "frames=10"]].concat());
    assert!(
        err.contains("sequence parameter `frames` is 10, not an odd number"),
        "{err}"
    );
    let err = fails(&[&base[..], &["--method", "hmm", "--set", "steps=3"]].concat());
    assert!(err.contains("unknown field `steps`"), "{err}");
    let corridor = shared.join("datasets/corridor");
    let err = fails(&[
        "sequence",
        "--dataset",
        corridor.to_str().unwrap(),
        "--similarity",
        "hog.npy",
        "--method",
        "hmm",
    ]);
    assert!(err.contains("hog.npy") && err.contains("1192"), "{err}");
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
