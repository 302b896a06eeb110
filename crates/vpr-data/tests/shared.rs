//! Reading the real shared files: VPR-Bench's ground truth and precomputed matches, and the five
//! datasets in VPR-Bench's layout.

use std::path::Path;

use vpr_data::testing::shared_dir;
use vpr_data::{Dataset, Gaps, GroundTruth, read_precomputed};

#[test]
fn reads_every_vpr_bench_ground_truth_file() {
    let Some(shared) = shared_dir() else { return };
    // (folder, rows, first row's refs, last row's refs), from numpy.load(allow_pickle=True).
    let expected: &[(&str, usize, &[usize], &[usize])] = &[
        ("17places", 406, &[0, 1, 2], &[403, 404, 405, 406, 407]),
        (
            "CrossSeason_CoHOG_Dataset",
            191,
            &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9],
            &[190],
        ),
        ("ESSEX3IN1_dataset", 210, &[0], &[209]),
        (
            "GardensPointWalking",
            200,
            &[0, 1, 2],
            &[197, 198, 199, 200, 201],
        ),
        ("GardensPoint_TN", 400, &[0, 1, 2, 3], &[]),
        ("Living", 32, &[0, 1], &[30, 31]),
        ("Nordland", 2760, &[0, 1], &[27589, 27590, 27591]),
        ("SPEDTEST", 607, &[0], &[606]),
        ("corridor", 111, &[0, 1, 2], &[108, 109, 110]),
        ("oneimage", 10, &[0, 1, 2], &[7, 8, 9]),
    ];
    let root = shared.join("vpr-bench/ground-truth");
    let mut seen = 0;
    for entry in std::fs::read_dir(&root).unwrap() {
        let path = entry.unwrap().path().join("ground_truth_new.npy");
        let gt = GroundTruth::read(&path).unwrap_or_else(|e| panic!("{e:#}"));
        assert!(gt.n_queries() > 0, "{}", path.display());
        seen += 1;
    }
    assert_eq!(
        seen,
        14,
        "every ground-truth folder under {}",
        root.display()
    );
    for &(name, rows, first, last) in expected {
        let gt = GroundTruth::read(&root.join(name).join("ground_truth_new.npy")).unwrap();
        assert_eq!(gt.n_queries(), rows, "{name}");
        assert_eq!(gt.correct(0), first, "{name}");
        assert_eq!(gt.correct(rows - 1), last, "{name}");
    }
    let tn = GroundTruth::read(&root.join("GardensPoint_TN/ground_truth_new.npy")).unwrap();
    assert!(
        tn.n_without_match() > 0,
        "GardensPoint_TN marks true negatives with [-1]"
    );
}

#[test]
fn opens_the_five_shared_datasets() {
    let Some(shared) = shared_dir() else { return };
    let expected = [
        ("corridor", 111, 0),
        ("essex3in1-thumbs", 210, 0),
        ("gardens-point-thumbs", 200, 2),
        ("nordland-trimmed", 1192, 0),
        ("sped-thumbs", 607, 0),
    ];
    for (name, n, clipped) in expected {
        let dir = shared.join("datasets").join(name);
        // Gardens Point's ground truth names references past the last one: allowed only when
        // asked for (its manifest entry does).
        let gaps = if clipped > 0 {
            let refused = Dataset::open(&dir).unwrap_err().to_string();
            assert!(
                refused
                    .ends_with("query 198 lists reference 200, but the dataset has 200 references"),
                "{refused}"
            );
            Gaps::Allow
        } else {
            Gaps::Refuse
        };
        let ds = Dataset::open_with(&dir, gaps).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!((ds.n_queries(), ds.n_refs()), (n, n), "{name}");
        assert_eq!(ds.bind_report().rows_clipped, clipped, "{name}");
        assert_eq!(ds.ground_truth().n_without_match(), 0, "{name}");
        let file = |p: &Path| p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(file(&ds.queries()[10]).starts_with("0000010."), "{name}");
        let img = ds.load_ref(n - 1).unwrap();
        assert!(img.width() > 0 && img.height() > 0);
    }
    let corridor = Dataset::open(&shared.join("datasets/corridor")).unwrap();
    let img = corridor.load_query(0).unwrap();
    assert_eq!((img.width(), img.height()), (160, 120));
}

#[test]
fn imports_vpr_bench_precomputed_matrices_of_every_dtype() {
    let Some(shared) = shared_dir() else { return };
    let dir = shared.join("vpr-bench/precomputed_matches/SPEDTEST");
    // (technique, element dtype in the file, matrix min and max from numpy).
    let expected = [
        ("NetVLAD", -0.08273703, 0.6622226),
        ("HOG", 0.33541518449783325, 0.9561899304389954),
        ("CoHOG", 0.6653027, 0.9669802),
        ("ap-gem-r101", -0.15249510580821868, 0.8353226308017846),
        ("AMOSNet", -0.609145191288917, 0.7190930402166487),
    ];
    for (t, lo, hi) in expected {
        let p = read_precomputed(&dir.join(t).join("precomputed_data_corrected.npy"))
            .unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(p.similarity.dim(), (607, 607), "{t}");
        let min = p.similarity.iter().copied().fold(f32::INFINITY, f32::min);
        let max = p
            .similarity
            .iter()
            .copied()
            .fold(f32::NEG_INFINITY, f32::max);
        assert_eq!((min, max), (lo as f32, hi as f32), "{t}");
        assert_eq!(p.query_indices, (0..607).collect::<Vec<_>>(), "{t}");
        // VPR-Bench's retrieved reference is the argmax of each row.
        for q in [0, 1, 300, 606] {
            let row = p.similarity.row(q);
            let best = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            assert_eq!(row[p.retrieved[q] as usize], best, "{t} query {q}");
            assert!((p.best_scores[q] - best).abs() < 1e-6, "{t} query {q}");
        }
    }
    let hog = read_precomputed(&dir.join("HOG/precomputed_data_corrected.npy")).unwrap();
    assert_eq!(hog.retrieved[..5], [77, 505, 2, 3, 4]);
    assert_eq!(hog.encode_seconds, 0.007374907246924311);
    assert_eq!(hog.match_seconds, 2.6783505318341476e-05);
}
