//! End to end on VPR-Bench's SPEDTEST matrices: `vpr fuse` streamed in blocks, and
//! `vpr labels` of the `vpr-bench-spedtest` experiment with the known pair recalls.

use std::process::Command;

use vpr_tests::{run_vpr, shared_dir, vpr_bin};

#[test]
fn fuse_streams_blocks_and_labels_give_the_known_pair_recalls() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let pre = shared.join("vpr-bench/precomputed_matches/SPEDTEST");
    let dataset = shared.join("datasets/sped-thumbs");
    let dataset = dataset.to_str().unwrap();
    for t in ["NetVLAD", "HOG"] {
        let input = pre.join(t).join("precomputed_data_corrected.npy");
        run_vpr(
            &[
                "import",
                "vpr-bench",
                input.to_str().unwrap(),
                "--out",
                &format!("{t}.npy"),
            ],
            tmp.path(),
        );
    }
    let pair = ["--similarity", "NetVLAD.npy", "--similarity", "HOG.npy"];
    // Blocks of 100 queries (607 is not a multiple) fuse to the same Recall@1 as VPR-Bench's.
    run_vpr(
        &[
            &["fuse"],
            &pair[..],
            &["--out", "fused.npy", "--block", "100"],
        ]
        .concat(),
        tmp.path(),
    );
    let out = run_vpr(
        &[
            "recall",
            "--dataset",
            dataset,
            "--similarity",
            "fused.npy",
            "--json",
        ],
        tmp.path(),
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((json["recall@1"].as_f64().unwrap() - 0.7578).abs() < 5e-5);

    // A file that is not a float matrix (a VPR-Bench pickle) is named, and nothing is written.
    let other =
        shared.join("vpr-bench/precomputed_matches/SPEDTEST/CoHOG/precomputed_data_corrected.npy");
    let out = Command::new(vpr_bin())
        .args([
            "fuse",
            "--similarity",
            "NetVLAD.npy",
            "--similarity",
            other.to_str().unwrap(),
            "--out",
            "bad.npy",
        ])
        .current_dir(tmp.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && !stderr.contains("panicked"),
        "{stderr}"
    );
    assert!(
        stderr.contains("precomputed_data_corrected.npy: not a valid .npy file")
            || stderr.contains("expected little-endian f4 or f8"),
        "{stderr}"
    );
    assert!(!tmp.path().join("bad.npy").exists());

    let data_root = shared.join("datasets");
    let bench = shared.join("vpr-bench");
    let args = [
        "--data-root",
        data_root.to_str().unwrap(),
        "--artifacts",
        "artifacts",
        "labels",
        "--experiment",
        "vpr-bench-spedtest",
        "--vpr-bench-dir",
        bench.to_str().unwrap(),
        "--json",
    ];
    let first = run_vpr(&args, tmp.path()).stdout;
    let report: serde_json::Value = serde_json::from_slice(&first).unwrap();
    let ds = &report[0];
    assert_eq!(ds["dataset"], "sped-thumbs");
    assert_eq!(ds["table_one"]["curated"]["train"], 323);
    let pair_r1 = |name: &str| {
        ds["all"]["pairs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["candidate"] == name)
            .unwrap()["positive_rate"]
            .as_f64()
            .unwrap()
    };
    for (t, r1) in [
        ("AMOSNet", 0.8237),
        ("HybridNet", 0.8254),
        ("denseVLAD", 0.7974),
        ("CoHOG", 0.7002),
    ] {
        assert!(
            (pair_r1(&format!("vpr-bench/{t}")) - r1).abs() < 5e-5,
            "{t}"
        );
    }
    // A rerun reads the imported matrices back from the artifact store and says the same.
    assert_eq!(run_vpr(&args, tmp.path()).stdout, first);
    assert!(tmp.path().join("artifacts/sped-thumbs/labels").is_dir());
}
