//! `vpr recall`'s metrics on any matrix and ground truth (VPR-Bench's pickle, the CSV,
//! VPR_Tutorial's `.npz` with soft ground truth) and `vpr gt` making ground truth from UTM file
//! names and CSV positions, run as the real binary on the shared data.

use std::path::{Path, PathBuf};

use vpr_data::{Dataset, GroundTruth};
use vpr_tests::{fails, run_vpr, shared_dir};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/metrics")
}

fn json_of(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).expect("vpr recall --json prints one object")
}

fn check(got: &serde_json::Value, want: &serde_json::Value) {
    for (key, w) in want.as_object().unwrap() {
        let (g, w) = (got[key].as_f64(), w.as_f64());
        assert!(
            g.zip(w).is_some_and(|(g, w)| (g - w).abs() <= 1e-12),
            "{key}: {g:?} vs {w:?}"
        );
    }
}

#[test]
fn recall_with_vpr_tutorial_s_hard_and_soft_ground_truth_equals_the_numpy_reference() {
    let tmp = tempfile::tempdir().unwrap();
    let f = fixtures();
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f.join("expected.json")).unwrap()).unwrap();
    let s = f.join("similarity.npy");
    let s = s.to_str().unwrap();
    let base = ["recall", "--similarity", s, "--n", "1,2,5,10", "--json"];
    // The .npz holds GTsoft, so its soft-only matches are left out.
    let npz = f.join("gt_compressed.npz");
    let mut args = base.to_vec();
    args.extend(["--ground-truth", npz.to_str().unwrap()]);
    check(
        &json_of(&run_vpr(&args, tmp.path())),
        &expected["hard_and_soft"],
    );
    // The same hard rows as the project's CSV: the hard figures; then GTsoft given apart.
    let rows: Vec<Vec<usize>> = serde_json::from_value(expected["hard_rows"].clone()).unwrap();
    let csv = tmp.path().join("gt.csv");
    GroundTruth::from_rows(&csv, rows).write_csv(&csv).unwrap();
    let mut args = base.to_vec();
    args.extend(["--ground-truth", csv.to_str().unwrap()]);
    check(&json_of(&run_vpr(&args, tmp.path())), &expected["hard"]);
    let plain = f.join("gt.npz");
    args.extend(["--soft-ground-truth", plain.to_str().unwrap()]);
    check(
        &json_of(&run_vpr(&args, tmp.path())),
        &expected["hard_and_soft"],
    );

    // A matrix of another shape than the ground truth is refused, naming the file.
    let other = tmp.path().join("other.npy");
    vpr_data::npy::write_array(&other, &ndarray::Array2::<f32>::zeros((30, 39))).unwrap();
    let e = fails(
        &[
            "recall",
            "--similarity",
            other.to_str().unwrap(),
            "--ground-truth",
            npz.to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(
        e.contains(&format!(
            "{}:GThard: array of shape [40, 30], expected 39 references × 30 queries, the \
             similarity matrix's (transposed)",
            npz.display()
        )),
        "{e}"
    );
    let e = fails(
        &[
            "recall",
            "--similarity",
            s,
            "--similarity",
            other.to_str().unwrap(),
            "--ground-truth",
            npz.to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(
        e.contains(&format!(
            "{}: similarity matrix is (30, 39)",
            other.display()
        )),
        "{e}"
    );
    let e = fails(
        &[
            "recall",
            "--similarity",
            s,
            "--ground-truth",
            npz.to_str().unwrap(),
            "--n",
            "0",
        ],
        tmp.path(),
    );
    assert!(e.contains("recall needs at least one N ≥ 1"), "{e}");
}

#[test]
fn recall_on_spedtest_netvlad_gives_vpr_bench_s_figures() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let pre = shared
        .join("vpr-bench/precomputed_matches/SPEDTEST/NetVLAD/precomputed_data_corrected.npy");
    let dataset = shared.join("datasets/sped-thumbs");
    let out = tmp.path().join("netvlad.npy");
    run_vpr(
        &[
            "import",
            "vpr-bench",
            pre.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        tmp.path(),
    );
    let json = json_of(&run_vpr(
        &[
            "recall",
            "--dataset",
            dataset.to_str().unwrap(),
            "--similarity",
            out.to_str().unwrap(),
            "--n",
            "1,5,10,20,50",
            "--json",
        ],
        tmp.path(),
    ));
    // Recall@1 as shared/README.md states it; AUC-PR, R@100P and EP as VPR-Bench's own code
    // gives them on the same outputs (tests/fixtures/pr/cases.json, "real").
    assert!((json["recall@1"].as_f64().unwrap() - 0.6787).abs() < 5e-5);
    let r: Vec<f64> = [
        "recall@1",
        "recall@5",
        "recall@10",
        "recall@20",
        "recall@50",
    ]
    .iter()
    .map(|k| json[*k].as_f64().unwrap())
    .collect();
    assert!(r.windows(2).all(|w| w[0] <= w[1]) && r[4] <= 1.0, "{r:?}");
    let fixture: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/pr/cases.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let real = &fixture["real"];
    for (ours, theirs) in [
        ("pr_auc", "auc"),
        ("recall@100p", "recall_at_full_precision"),
        ("extended_precision", "extended_precision"),
    ] {
        let (a, b) = (json[ours].as_f64().unwrap(), real[theirs].as_f64().unwrap());
        assert!((a - b).abs() < 1e-9, "{ours}: {a} vs {b}");
    }
    assert_eq!(json["queries"], 607);
}

/// A UTM file name in VPR-methods-evaluation's convention.
fn utm_name(east: f64, north: f64) -> String {
    format!("@{east:010.2}@{north:010.2}@10@S@37.7@-122.4@@@@@@@@.jpg")
}

/// References every 10 m east along a street, queries every 20 m, 3 m further east and 4 m
/// north, and one query far away; images are corridor's, written in an order other than the
/// names' so that only name order can give the expected indices.
fn utm_dataset(shared: &Path, root: &Path) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let corridor = Dataset::open(&shared.join("datasets/corridor")).unwrap();
    let refs: Vec<[f64; 2]> = (0..12)
        .map(|k| [543_000.0 + 10.0 * f64::from(k), 4_178_000.0])
        .collect();
    let mut queries: Vec<[f64; 2]> = (0..6)
        .map(|j| [543_003.0 + 20.0 * f64::from(j), 4_178_004.0])
        .collect();
    queries.push([544_000.0, 4_179_000.0]);
    for (side, points, images) in [
        ("database", &refs, corridor.refs()),
        ("queries", &queries, corridor.queries()),
    ] {
        std::fs::create_dir_all(root.join(side)).unwrap();
        for (i, p) in points.iter().enumerate().rev() {
            std::fs::copy(&images[i], root.join(side).join(utm_name(p[0], p[1]))).unwrap();
        }
    }
    (queries, refs)
}

#[test]
fn ground_truth_from_utm_names_is_exactly_the_references_within_the_radius() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("street");
    let (queries, refs) = utm_dataset(&shared, &root);
    let out = root.join("ground_truth_new.npy");
    let (root_s, out_s) = (root.to_str().unwrap(), out.to_str().unwrap());
    run_vpr(
        &[
            "gt",
            "from-utm",
            "--dataset",
            root_s,
            "--radius",
            "25",
            "--out",
            out_s,
        ],
        tmp.path(),
    );
    let gt = GroundTruth::read(&out).unwrap();
    // By hand: query 0 at x = 3 is 5.0, 8.1 and 17.5 m from refs 0–2 and 27.3 m from ref 3.
    assert_eq!(gt.correct(0), &[0, 1, 2]);
    assert_eq!(gt.correct(1), &[0, 1, 2, 3, 4]);
    assert!(gt.correct(6).is_empty(), "the far query has no match");
    // Every row, by brute force over the positions.
    for (q, p) in queries.iter().enumerate() {
        let want: Vec<usize> = (0..refs.len())
            .filter(|&r| ((p[0] - refs[r][0]).powi(2) + (p[1] - refs[r][1]).powi(2)).sqrt() <= 25.0)
            .collect();
        assert_eq!(gt.correct(q), want.as_slice(), "query {q}");
    }
    // The toolkit reads the folder in the same order: a technique's matrix scores against it.
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(
        ds.refs()[3].file_name().unwrap().to_str().unwrap(),
        utm_name(543_030.0, 4_178_000.0)
    );
    let s = tmp.path().join("hog.npy");
    run_vpr(
        &[
            "similarity",
            "--dataset",
            root_s,
            "--technique",
            "hog",
            "--out",
            s.to_str().unwrap(),
        ],
        tmp.path(),
    );
    let json = json_of(&run_vpr(
        &[
            "recall",
            "--dataset",
            root_s,
            "--similarity",
            s.to_str().unwrap(),
            "--json",
        ],
        tmp.path(),
    ));
    assert_eq!(json["queries"], 7);
    assert_eq!(json["queries_with_match"], 6);

    // Bad inputs: an existing output, a radius ≤ 0, a name without coordinates.
    let e = fails(
        &["gt", "from-utm", "--dataset", root_s, "--out", out_s],
        tmp.path(),
    );
    assert!(
        e.contains(&format!("{out_s}: already exists; refusing to replace it")),
        "{e}"
    );
    let other = tmp.path().join("gt.npy");
    let other_s = other.to_str().unwrap();
    for radius in ["--radius=0", "--radius=-5", "--radius=nan"] {
        let e = fails(
            &[
                "gt",
                "from-utm",
                "--dataset",
                root_s,
                radius,
                "--out",
                other_s,
            ],
            tmp.path(),
        );
        assert!(e.contains("not a finite number above 0"), "{e}");
    }
    let plain = root.join("queries/0000001.jpg");
    std::fs::copy(corridor_image(&shared), &plain).unwrap();
    let e = fails(
        &["gt", "from-utm", "--dataset", root_s, "--out", other_s],
        tmp.path(),
    );
    assert!(
        e.contains(&format!(
            "{}: the file name has no coordinates",
            plain.display()
        )),
        "{e}"
    );
    assert!(!other.exists(), "nothing is written on an error");
}

fn corridor_image(shared: &Path) -> PathBuf {
    Dataset::open(&shared.join("datasets/corridor"))
        .unwrap()
        .queries()[0]
        .clone()
}

#[test]
fn ground_truth_from_csv_positions_and_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(dir.join("q.csv"), "name,x,y\na,0,0\nb,30,40\nc,100,0\n").unwrap();
    std::fs::write(dir.join("r.csv"), "x,y\n0,10\n30,0\n27,36\n").unwrap();
    let out = dir.join("gt.csv");
    run_vpr(
        &[
            "gt",
            "from-csv",
            "--queries",
            "q.csv",
            "--refs",
            "r.csv",
            "--radius",
            "10",
            "--out",
            "gt.csv",
        ],
        dir,
    );
    let gt = GroundTruth::read(&out).unwrap();
    // Query a is exactly 10 m from ref 0 (within); b is 5 m from ref 2; c has none.
    assert_eq!(gt.correct(0), &[0]);
    assert_eq!(gt.correct(1), &[2]);
    assert!(gt.correct(2).is_empty());

    std::fs::write(dir.join("qf.csv"), "frame\n10\n20\n").unwrap();
    std::fs::write(dir.join("rf.csv"), "frame\n8\n9\n10\n11\n12\n13\n22\n").unwrap();
    run_vpr(
        &[
            "gt",
            "from-csv",
            "--queries",
            "qf.csv",
            "--refs",
            "rf.csv",
            "--radius",
            "2",
            "--out",
            "frames.npy",
        ],
        dir,
    );
    let gt = GroundTruth::read(&dir.join("frames.npy")).unwrap();
    assert_eq!(gt.correct(0), &[0, 1, 2, 3, 4]);
    assert_eq!(gt.correct(1), &[6]);

    // Bad inputs name the file and the line, or the mismatch.
    std::fs::write(dir.join("bad.csv"), "x,y\n0,1\n2,north\n").unwrap();
    let e = fails(
        &[
            "gt",
            "from-csv",
            "--queries",
            "bad.csv",
            "--refs",
            "r.csv",
            "--radius",
            "5",
            "--out",
            "x.csv",
        ],
        dir,
    );
    assert!(
        e.contains("bad.csv: line 3: `north` is not a finite number"),
        "{e}"
    );
    let e = fails(
        &[
            "gt",
            "from-csv",
            "--queries",
            "q.csv",
            "--refs",
            "rf.csv",
            "--radius",
            "5",
            "--out",
            "x.csv",
        ],
        dir,
    );
    assert!(
        e.contains("q.csv and rf.csv: one gives positions in metres, the other frames"),
        "{e}"
    );
    let e = fails(
        &[
            "gt",
            "from-csv",
            "--queries",
            "q.csv",
            "--refs",
            "r.csv",
            "--radius",
            "5",
            "--out",
            "q.csv",
            "--force",
        ],
        dir,
    );
    assert!(e.contains("is also an input of this command"), "{e}");
    assert!(!dir.join("x.csv").exists());
}
