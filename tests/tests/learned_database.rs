//! A database whose base technique learns its state as an ONNX technique (`resnet-s2-vlad`: a
//! `vlad` vocabulary learned on the experiment's training split) is built and localises against:
//! `vpr localize` finds the vocabulary the experiment learned whatever the technique's kind,
//! where it once treated only DenseVLAD as learned and refused the database.

use std::fs;
use std::path::Path;

use vpr_tests::{run_vpr, shared_dir};

const EXPERIMENT: &str = r#"
name = "learned-base"
datasets = [
    { name = "corridor", role = "combined" },
    { name = "essex3in1-thumbs", role = "unseen" },
]
base = "resnet-s2-vlad"
candidates = ["sad", "hog-128"]
[classifier]
pca_dims = 16
seed = 3
"#;

/// A copy of the project's manifests with the experiment added, so that `localize` finds it by
/// the name the database records.
fn manifests_with_experiment(dir: &Path) {
    let project = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests");
    fs::create_dir_all(dir.join("experiments")).unwrap();
    for entry in fs::read_dir(&project).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            fs::copy(&path, dir.join(path.file_name().unwrap())).unwrap();
        }
    }
    fs::write(dir.join("experiments/learned-base.toml"), EXPERIMENT).unwrap();
}

#[test]
fn a_database_with_a_learned_onnx_base_localises() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let manifests = tmp.path().join("manifests");
    manifests_with_experiment(&manifests);
    let data_root = shared.join("datasets");
    let run = |cmd: &[&str]| {
        let mut args = vec![
            "--data-root",
            data_root.to_str().unwrap(),
            "--artifacts",
            "artifacts",
            "--manifests",
            manifests.to_str().unwrap(),
            "--quiet",
        ];
        args.extend_from_slice(cmd);
        run_vpr(&args, tmp.path()).stdout
    };
    let exp = ["--experiment", "learned-base"];
    run(&[&["train"][..], &exp].concat());
    let db = tmp.path().join("db");
    run(&[&["index", "build", "--out", db.to_str().unwrap()][..], &exp].concat());
    let index: serde_json::Value =
        serde_json::from_slice(&fs::read(db.join("index.json")).unwrap()).unwrap();
    assert_eq!(index["base"], "resnet-s2-vlad");
    assert_eq!(index["dataset"], "essex3in1-thumbs");

    let summary = tmp.path().join("online.json");
    let out = run(&[
        "localize",
        "--db",
        db.to_str().unwrap(),
        "--own-queries",
        "--summary",
        summary.to_str().unwrap(),
    ]);
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 210, "one line per essex query");
    for line in &lines {
        assert_eq!(line["top"].as_array().unwrap().len(), 5, "{line}");
        let chosen = line["chosen"].as_str().unwrap();
        assert!(["sad", "hog-128"].contains(&chosen), "{line}");
    }
    let online: serde_json::Value = serde_json::from_slice(&fs::read(&summary).unwrap()).unwrap();
    let recall = online["strategies"][0]["recall_at_1"].as_f64().unwrap();
    let hits = lines.iter().filter(|l| l["correct"] == true).count();
    assert!(
        (recall - hits as f64 / 210.0).abs() < 1e-12,
        "{recall} vs {hits}/210"
    );
}
