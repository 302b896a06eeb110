//! End to end through the classifier's stages on real data: `vpr labels`, `vpr train` and
//! `vpr predict` on a small experiment (HOG base, SAD and CoHOG candidates, two combined
//! datasets and one unseen), then every reported Recall@1 recomputed from the stored artifacts.

use std::fs;
use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2};
use vpr_data::npy::read_array;
use vpr_tests::{run_vpr, shared_dir};

const EXPERIMENT: &str = r#"
name = "small"
datasets = [
    { name = "corridor", role = "combined" },
    { name = "gardens-point-thumbs", role = "combined" },
    { name = "essex3in1-thumbs", role = "unseen" },
]
base = "hog-128"
candidates = ["sad", "cohog-128"]
[classifier]
pca_dims = 32
seed = 7
"#;

/// The one artifact under `dir` whose name starts with `kind-` and ends with `.ext`.
fn artifact(dir: &Path, kind: &str, ext: &str) -> PathBuf {
    let found: Vec<PathBuf> = fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with(&format!("{kind}-")) && name.ends_with(&format!(".{ext}"))
        })
        .collect();
    assert_eq!(found.len(), 1, "{kind} in {}: {found:?}", dir.display());
    found[0].clone()
}

#[test]
fn labels_train_predict_and_recompute_the_table() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let exp = tmp.path().join("small.toml");
    fs::write(&exp, EXPERIMENT).unwrap();
    let data_root = shared.join("datasets");
    let common = [
        "--data-root",
        data_root.to_str().unwrap(),
        "--artifacts",
        "artifacts",
        "--quiet",
    ];
    let exp_path = exp.to_str().unwrap().to_owned();
    let with = |cmd: &[&'static str]| -> Vec<String> {
        common
            .iter()
            .chain(cmd)
            .map(|s| s.to_string())
            .chain(["--experiment".to_owned(), exp_path.clone()])
            .collect()
    };
    let run = |cmd: &[&'static str]| {
        let args = with(cmd);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        run_vpr(&args, tmp.path()).stdout
    };

    let labels = run(&["labels", "--json"]);
    let labels: serde_json::Value = serde_json::from_slice(&labels).unwrap();
    let curated_train: u64 = labels
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["table_one"]["curated"]["train"].as_u64().unwrap())
        .sum();
    assert_eq!(
        labels[2]["table_one"]["all"]["test"], 210,
        "essex is test only"
    );

    let out = String::from_utf8(run(&["train"])).unwrap();
    assert!(
        out.starts_with(&format!("trained on {curated_train} queries")),
        "{out}"
    );
    let model = artifact(
        &tmp.path().join("artifacts/_/small"),
        "model",
        "safetensors",
    );
    let first = fs::read(&model).unwrap();
    // Training again with the same seed writes the same bytes.
    run(&["train"]);
    assert!(
        fs::read(&model).unwrap() == first,
        "retraining changed the model"
    );

    let predicted = run(&["predict", "--json"]);
    let results: serde_json::Value = serde_json::from_slice(&predicted).unwrap();
    let expected_tests = [
        ("corridor", 111 - 88),
        ("gardens-point-thumbs", 200 - 160),
        ("essex3in1-thumbs", 210),
    ];
    for (r, (name, tests)) in results.as_array().unwrap().iter().zip(expected_tests) {
        assert_eq!(r["dataset"], name);
        assert_eq!(r["test_queries"], tests);
        // Recompute "ours", "base" and "oracle" from the stored labels and predictions.
        let ds_dir = tmp.path().join("artifacts").join(name);
        let pairs: Array2<u8> =
            read_array(&artifact(&ds_dir.join("labels"), "pairs", "npy")).unwrap();
        let alone: Array2<u8> =
            read_array(&artifact(&ds_dir.join("labels"), "alone", "npy")).unwrap();
        let chosen: Array1<i64> =
            read_array(&artifact(&ds_dir.join("small"), "predictions", "npy")).unwrap();
        let n = pairs.nrows();
        assert_eq!(chosen.len(), n);
        let test = (n - tests)..n;
        let share = |hit: &dyn Fn(usize) -> bool| {
            test.clone().filter(|&q| hit(q)).count() as f64 / tests as f64
        };
        let ours = share(&|q| pairs[[q, chosen[q] as usize]] == 1);
        let base = share(&|q| alone[[q, 0]] == 1);
        let oracle = share(&|q| pairs.row(q).iter().any(|&v| v == 1));
        // serde_json's float parsing may be one ulp off the printed value.
        let close = |key: &str, v: f64| {
            assert!((r[key].as_f64().unwrap() - v).abs() < 1e-12, "{name} {key}")
        };
        close("ours", ours);
        close("base", base);
        close("oracle", oracle);
        assert!(ours <= oracle);
        let shares: f64 = r["chosen_share"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s[1].as_f64().unwrap())
            .sum();
        assert!((shares - 1.0).abs() < 1e-9);
    }
}
