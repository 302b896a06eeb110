//! DenseVLAD end to end: `vpr similarity --technique densevlad-128` on a shared dataset learns
//! its vocabulary and PCA from the dataset's references (the documented fallback outside an
//! experiment), keeps them in the artifact store, and localises.

use vpr_tests::{run_vpr, shared_dir};

/// Recall@1 DenseVLAD must reach on gardens-point-thumbs (200 queries; measured 0.885, where
/// resnet-s2 has 0.625 on the test split).
const FLOOR: f64 = 0.80;

#[test]
fn densevlad_similarity_localises_gardens_point() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let dataset = shared.join("datasets/gardens-point-thumbs");
    let dataset = dataset.to_str().unwrap();
    let sim = |out: &str| {
        run_vpr(
            &[
                "--artifacts",
                "artifacts",
                "similarity",
                "--allow-gaps",
                "--dataset",
                dataset,
                "--technique",
                "densevlad-128",
                "--out",
                out,
            ],
            tmp.path(),
        )
    };
    sim("dv.npy");
    let out = run_vpr(
        &[
            "recall",
            "--allow-gaps",
            "--dataset",
            dataset,
            "--similarity",
            "dv.npy",
            "--json",
        ],
        tmp.path(),
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let r1 = json["recall@1"].as_f64().unwrap();
    assert!(r1 >= FLOOR, "densevlad-128 Recall@1 {r1} below {FLOOR}");
    // The learned state is in the store, and a second run reuses it and every artifact.
    let store = tmp.path().join("artifacts/_/densevlad-128");
    let names: Vec<String> = std::fs::read_dir(&store)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names
            .iter()
            .any(|n| n.starts_with("vocabulary-") && n.ends_with(".npy"))
    );
    assert!(
        names
            .iter()
            .any(|n| n.starts_with("pca-") && n.ends_with(".npy"))
    );
    sim("again.npy");
    let a = std::fs::read(tmp.path().join("dv.npy")).unwrap();
    let b = std::fs::read(tmp.path().join("again.npy")).unwrap();
    assert_eq!(a, b);
}
