//! hloc interop run as the real binary: global-features files written by h5py as hloc writes
//! them are imported as similarity matrices, the toolkit's descriptors are exported in that
//! format and come back as the technique's own similarity, and `vpr fuse --top-k --pairs`
//! writes hloc's retrieval pairs.

use std::path::{Path, PathBuf};

use vpr_data::hloc::{read_global_features, read_pairs};
use vpr_tests::{fails, run_vpr, shared_dir};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/hloc")
}

/// The fixture's tiny dataset: 3 queries and 4 references named as its features file names them.
fn tiny_dataset(root: &Path) {
    for (side, n) in [("query", 3), ("ref", 4)] {
        std::fs::create_dir_all(root.join(side)).unwrap();
        for i in 0..n {
            image::GrayImage::from_pixel(8, 6, image::Luma([40 * i as u8]))
                .save(root.join(side).join(format!("{i}.png")))
                .unwrap();
        }
    }
    let gt = vpr_data::GroundTruth::from_rows("gt", vec![vec![0], vec![1], vec![2]]);
    gt.write_csv(&root.join("ground_truth.csv")).unwrap();
}

#[test]
fn features_written_by_h5py_import_as_hloc_s_dot_products() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("tiny");
    tiny_dataset(&root);
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("expected.json")).unwrap())
            .unwrap();
    for stem in ["feats", "feats_half"] {
        let input = fixtures().join(format!("{stem}.h5"));
        let out = tmp.path().join(format!("{stem}.npy"));
        run_vpr(
            &[
                "import",
                "hloc",
                input.to_str().unwrap(),
                "--dataset",
                root.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            tmp.path(),
        );
        let m = vpr_data::npy::read_matrix_f32(&out).unwrap();
        assert_eq!(m.dim(), (3, 4), "{stem}");
        let want = &expected[stem]["similarity"];
        for ((q, r), &v) in m.indexed_iter() {
            let w = want[q][r].as_f64().unwrap();
            assert!(
                (f64::from(v) - w).abs() < 1e-6,
                "{stem} [{q}, {r}]: {v} vs {w}"
            );
        }
        // The same ranking as hloc's pairs, written by `vpr fuse --top-k --pairs`.
        let pairs = tmp.path().join(format!("pairs-{stem}.txt"));
        run_vpr(
            &[
                "fuse",
                "--similarity",
                out.to_str().unwrap(),
                "--top-k",
                "2",
                "--dataset",
                root.to_str().unwrap(),
                "--pairs",
                pairs.to_str().unwrap(),
                "--out",
                tmp.path().join("top.npy").to_str().unwrap(),
            ],
            tmp.path(),
        );
        let got = read_pairs(&pairs).unwrap();
        let want: Vec<(String, String)> =
            serde_json::from_value(expected[stem]["pairs"].clone()).unwrap();
        assert_eq!(got, want, "{stem}");
        // hloc joins lines with a newline and none after the last.
        assert!(!std::fs::read_to_string(&pairs).unwrap().ends_with('\n'));
    }
    // A dataset whose images the file does not describe is refused, naming the image.
    let other = tmp.path().join("other");
    tiny_dataset(&other);
    std::fs::copy(other.join("ref/0.png"), other.join("ref/4.png")).unwrap();
    let input = fixtures().join("feats.h5");
    let e = fails(
        &[
            "import",
            "hloc",
            input.to_str().unwrap(),
            "--dataset",
            other.to_str().unwrap(),
            "--out",
            tmp.path().join("x.npy").to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(
        e.contains(&format!(
            "{}: hdf5: no global descriptor for image ref/4.png",
            input.display()
        )),
        "{e}"
    );
    let e = fails(
        &[
            "import",
            "hloc",
            root.join("query/0.png").to_str().unwrap(),
            "--dataset",
            root.to_str().unwrap(),
            "--out",
            tmp.path().join("x.npy").to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(e.contains("0.png: hdf5: "), "{e}");
}

#[test]
fn exported_descriptors_give_back_the_technique_s_similarity() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let corridor = shared.join("datasets/corridor");
    let corridor = corridor.to_str().unwrap();
    let hog = tmp.path().join("hog.npy");
    run_vpr(
        &[
            "similarity",
            "--dataset",
            corridor,
            "--technique",
            "hog",
            "--out",
            hog.to_str().unwrap(),
        ],
        tmp.path(),
    );
    let own = vpr_data::npy::read_matrix_f32(&hog).unwrap();
    for half in [false, true] {
        let feats = tmp.path().join(format!("global-feats-hog-{half}.h5"));
        let mut args = vec![
            "export",
            "hloc",
            "--dataset",
            corridor,
            "--technique",
            "hog",
            "--out",
            feats.to_str().unwrap(),
        ];
        if half {
            args.push("--half");
        }
        run_vpr(&args, tmp.path());
        let read = read_global_features(&feats).unwrap();
        assert_eq!(read.names.len(), 222);
        assert!(
            read.names.contains(&"query/0000000.jpg".to_owned()),
            "{:?}",
            &read.names[..3]
        );
        let back = tmp.path().join(format!("back-{half}.npy"));
        run_vpr(
            &[
                "import",
                "hloc",
                feats.to_str().unwrap(),
                "--dataset",
                corridor,
                "--out",
                back.to_str().unwrap(),
            ],
            tmp.path(),
        );
        let back = vpr_data::npy::read_matrix_f32(&back).unwrap();
        let worst = (&own - &back).iter().fold(0.0f32, |m, d| m.max(d.abs()));
        // float32 rows give the cosine to rounding; float16 to its 11-bit mantissa.
        let bound = if half { 2e-3 } else { 1e-5 };
        assert!(worst < bound, "half {half}: {worst}");
    }
    // The exported ranking as hloc's pairs on the shared data: each query's five best, best
    // first, the first the argmax of HOG's own matrix.
    let pairs = tmp.path().join("pairs-hog.txt");
    let top = tmp.path().join("top.npy");
    run_vpr(
        &[
            "fuse",
            "--similarity",
            tmp.path().join("back-false.npy").to_str().unwrap(),
            "--top-k",
            "5",
            "--dataset",
            corridor,
            "--pairs",
            pairs.to_str().unwrap(),
            "--out",
            top.to_str().unwrap(),
        ],
        tmp.path(),
    );
    let read = read_pairs(&pairs).unwrap();
    assert_eq!(read.len(), 111 * 5);
    for q in [0usize, 50, 110] {
        let best = vpr_fusion::argmax(own.row(q)).unwrap();
        assert_eq!(read[5 * q].0, format!("query/{q:07}.jpg"));
        assert_eq!(read[5 * q].1, format!("ref/{best:07}.jpg"), "query {q}");
    }
    // SAD scores by its own difference, not a cosine: refused, nothing written.
    let sad = tmp.path().join("sad.h5");
    let e = fails(
        &[
            "export",
            "hloc",
            "--dataset",
            corridor,
            "--technique",
            "sad",
            "--out",
            sad.to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(
        e.contains("sad: does not score by the cosine of its descriptors"),
        "{e}"
    );
    assert!(!sad.exists());
}
