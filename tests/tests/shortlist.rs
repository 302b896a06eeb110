//! Shortlist fusion (`vpr fuse --fusion shortlist:K`) on SPEDTEST with VPR-Bench's stored
//! outputs, NetVLAD the base: at K = 100 the number of top-1s that differ from exact MPF's is
//! what an independent numpy reference (`tests/fixtures/shortlist/generate.py`) finds for each
//! of nine partners; no certified top-1 is among them; both Recall@1s are the reference's, and
//! none moves by more than 0.005 (the other technique normalised over the shortlist and the
//! map's range sample of 64; over the shortlist alone CALC's fell by 0.0115); and a shortlist
//! of every reference is exact MPF's matrix, byte for byte.

use std::fs;
use std::path::Path;

use vpr_tests::{run_vpr, shared_dir, shortlist_counts};

/// `vpr recall --json`'s Recall@1 of a matrix on `dataset`.
fn recall_at_1(cwd: &Path, dataset: &str, matrix: &str) -> f64 {
    let out = run_vpr(
        &[
            "recall",
            "--dataset",
            dataset,
            "--similarity",
            matrix,
            "--json",
        ],
        cwd,
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    report["recall@1"].as_f64().unwrap()
}

/// `vpr fuse` of NetVLAD and `other` with `fusion` into `out`; what it said on stderr.
fn fuse(cwd: &Path, other: &str, fusion: &str, out: &str) -> String {
    let args = [
        "fuse",
        "--similarity",
        "NetVLAD.npy",
        "--similarity",
        other,
        "--out",
        out,
        "--fusion",
        fusion,
    ];
    String::from_utf8_lossy(&run_vpr(&args, cwd).stderr).into_owned()
}

#[test]
fn shortlist_fusion_matches_the_numpy_reference_and_whole_shortlists_are_mpf() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let cwd = tmp.path();
    let dataset = shared.join("datasets/sped-thumbs");
    let dataset = dataset.to_str().unwrap();
    let bench = shared.join("vpr-bench");
    let import = |name: &str| {
        run_vpr(
            &[
                "similarity",
                "--dataset",
                dataset,
                "--technique",
                &format!("vpr-bench/{name}"),
                "--vpr-bench-dir",
                bench.to_str().unwrap(),
                "--out",
                &format!("{name}.npy"),
            ],
            cwd,
        );
    };
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/shortlist/spedtest_k100.json");
    let expected: serde_json::Value = serde_json::from_slice(&fs::read(fixture).unwrap()).unwrap();
    let n_queries = expected["queries"].as_u64().unwrap() as usize;
    import("NetVLAD");
    for (name, moved) in expected["moved"].as_object().unwrap() {
        import(name);
        let other = format!("{name}.npy");
        fuse(cwd, &other, "mpf", "mpf.npy");
        let (certified, said_moved) =
            shortlist_counts(&fuse(cwd, &other, "shortlist:100", "short.npy"));
        assert_eq!(
            said_moved as u64,
            moved.as_u64().unwrap(),
            "{name}: moved top-1s"
        );
        // A certified top-1 is exact MPF's, so the certified and the moved never overlap.
        assert!(
            certified + said_moved <= n_queries,
            "{name}: {certified} + {said_moved}"
        );
        assert!(
            certified > n_queries / 4,
            "{name}: only {certified} certified"
        );
        let (exact, short) = (
            recall_at_1(cwd, dataset, "mpf.npy"),
            recall_at_1(cwd, dataset, "short.npy"),
        );
        let reference = &expected["recall_at_1"][name];
        assert!(
            (exact - reference["mpf"].as_f64().unwrap()).abs() < 1e-9
                && (short - reference["shortlist"].as_f64().unwrap()).abs() < 1e-9,
            "{name}: Recall@1 {exact} → {short}, the reference's {reference}"
        );
        assert!(
            (short - exact).abs() <= 0.005,
            "{name}: Recall@1 {exact} → {short} with {said_moved} moved"
        );
        eprintln!(
            "{name}: Recall@1 {exact:.4} → {short:.4} ({:+.4}), {said_moved} top-1s moved, {certified} certified",
            short - exact
        );
    }
    // K = every reference: exact MPF's bytes, every top-1 certified.
    let said = fuse(cwd, "HOG.npy", "shortlist:607", "all.npy");
    assert_eq!(shortlist_counts(&said), (n_queries, 0), "{said}");
    // The default fusion, without `--fusion`.
    let args = [
        "fuse",
        "--similarity",
        "NetVLAD.npy",
        "--similarity",
        "HOG.npy",
        "--out",
        "mpf.npy",
    ];
    run_vpr(&args, cwd);
    assert!(fs::read(cwd.join("all.npy")).unwrap() == fs::read(cwd.join("mpf.npy")).unwrap());
}
