//! End to end on the real shared data: fetch every dataset from the mirror into a fresh data
//! root, check it, and reproduce VPR-Bench's SPEDTEST figures from its precomputed matrices.

use vpr_tests::{run_vpr, shared_dir};

#[test]
fn fetch_then_check_every_shared_dataset() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let (data, mirror) = (data.to_str().unwrap(), shared.join("datasets"));
    let out = run_vpr(
        &[
            "--data-root",
            data,
            "--quiet",
            "data",
            "fetch",
            "--from",
            "mirror",
            "--mirror",
            mirror.to_str().unwrap(),
            "corridor",
            "gardens-point-thumbs",
            "sped-thumbs",
            "essex3in1-thumbs",
            "nordland-trimmed",
        ],
        tmp.path(),
    );
    let fetched = String::from_utf8(out.stdout).unwrap();
    assert_eq!(fetched.lines().count(), 5, "{fetched}");
    assert!(
        fetched
            .lines()
            .all(|l| l.contains("copied from") && l.ends_with("and verified"))
    );
    // A second fetch finds everything present and changes nothing.
    let out = run_vpr(
        &[
            "--data-root",
            data,
            "data",
            "fetch",
            "--experiment",
            "default",
        ],
        tmp.path(),
    );
    assert_eq!(
        String::from_utf8(out.stdout)
            .unwrap()
            .matches("present and verified")
            .count(),
        5
    );

    // Image sizes as PIL reads them: the thumbnails were cut from figure panels of varying height.
    let out = run_vpr(
        &[
            "--data-root",
            data,
            "--quiet",
            "data",
            "check",
            "--experiment",
            "default",
        ],
        tmp.path(),
    );
    let lines: Vec<String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect();
    assert_eq!(
        lines,
        [
            "corridor: 111 queries, 111 references, images 160x120, ground truth ok (0 without a true match), checksum ok",
            "gardens-point-thumbs: 200 queries, 200 references, images 97x45 to 97x54, ground truth ok (0 without a true match; 3 reference indices past the last reference ignored in 2 rows), checksum ok",
            "nordland-trimmed: 1192 queries, 1192 references, images 64x32, ground truth ok (0 without a true match), checksum ok",
            "sped-thumbs: 607 queries, 607 references, images 97x2 to 97x92, ground truth ok (0 without a true match), checksum ok",
            "essex3in1-thumbs: 210 queries, 210 references, images 97x50 to 97x104, ground truth ok (0 without a true match), checksum ok",
        ]
    );
}

#[test]
fn check_reads_all_vpr_bench_ground_truth_files() {
    let Some(shared) = shared_dir() else { return };
    let root = shared.join("vpr-bench/ground-truth");
    let mut files: Vec<String> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| {
            e.unwrap()
                .path()
                .join("ground_truth_new.npy")
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    files.sort();
    let mut args = vec!["data", "check"];
    args.extend(files.iter().map(String::as_str));
    let out = run_vpr(&args, &root);
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(stdout.lines().count(), 14, "{stdout}");
    let line = |name: &str| {
        stdout
            .lines()
            .find(|l| l.contains(&format!("/{name}/")))
            .unwrap_or_default()
            .to_owned()
    };
    assert!(
        line("SPEDTEST").ends_with(
            "ground truth of 607 queries, 0 without a true match, highest reference 606"
        )
    );
    assert!(line("Nordland").ends_with(
        "ground truth of 2760 queries, 0 without a true match, highest reference 27591"
    ));
    assert!(line("GardensPoint_TN").contains("ground truth of 400 queries"));
}

#[test]
fn spedtest_recall_matches_vpr_bench() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let pre = shared.join("vpr-bench/precomputed_matches/SPEDTEST");
    let dataset = shared.join("datasets/sped-thumbs");
    let dataset = dataset.to_str().unwrap();
    for t in ["NetVLAD", "HOG", "CoHOG", "HybridNet"] {
        let input = pre.join(t).join("precomputed_data_corrected.npy");
        let out = tmp.path().join(format!("{t}.npy"));
        run_vpr(
            &[
                "import",
                "vpr-bench",
                input.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--dataset",
                dataset,
            ],
            tmp.path(),
        );
    }
    let recall = |matrices: &[&str]| -> f64 {
        let mut args = vec!["recall", "--dataset", dataset, "--json"];
        for m in matrices {
            args.extend(["--similarity", m]);
        }
        let out = run_vpr(&args, tmp.path());
        let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(json["queries"], 607);
        json["recall@1"].as_f64().unwrap()
    };
    // VPR-Bench's figures (shared/README.md), to the four digits it states.
    let close = |a: f64, b: f64| (a - b).abs() < 5e-5;
    assert!(close(recall(&["NetVLAD.npy"]), 0.6787));
    assert!(close(recall(&["HOG.npy"]), 0.4992));
    assert!(close(recall(&["CoHOG.npy"]), 0.4942));
    assert!(close(recall(&["HybridNet.npy"]), 0.7941));
    assert!(close(recall(&["NetVLAD.npy", "HOG.npy"]), 0.7578));
    // Fusion does not depend on the order of the techniques.
    assert_eq!(
        recall(&["NetVLAD.npy", "HOG.npy"]),
        recall(&["HOG.npy", "NetVLAD.npy"])
    );
}
