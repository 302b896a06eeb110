//! Labels on VPR-Bench's real SPEDTEST matrices: each pair's positive rate is the Recall@1 of
//! MPF(NetVLAD, technique), which the paper's authors' numbers fix.

use vpr_data::testing::shared_dir;
use vpr_data::{Dataset, SplitParams, Splits, read_precomputed};
use vpr_labels::label;

#[test]
fn netvlad_pairs_on_spedtest_match_the_known_recalls() {
    let Some(shared) = shared_dir() else { return };
    let dir = shared.join("vpr-bench/precomputed_matches/SPEDTEST");
    let read = |t: &str| {
        read_precomputed(&dir.join(t).join("precomputed_data_corrected.npy"))
            .unwrap()
            .similarity
    };
    let known = [
        ("AMOSNet", 0.8237),
        ("AlexNet_VPR", 0.7232),
        ("CALC", 0.7117),
        ("CoHOG", 0.7002),
        ("HOG", 0.7578),
        ("HybridNet", 0.8254),
        ("RegionVLAD", 0.7381),
        ("ap-gem-r101", 0.7216),
        ("denseVLAD", 0.7974),
    ];
    let base = read("NetVLAD");
    let matrices: Vec<_> = known.iter().map(|(t, _)| read(t)).collect();
    let candidates: Vec<_> = known
        .iter()
        .zip(&matrices)
        .map(|((t, _), m)| (*t, m.view()))
        .collect();
    let ds = Dataset::open(&shared.join("datasets/sped-thumbs")).unwrap();
    let labels = label(("NetVLAD", base.view()), &candidates, ds.ground_truth()).unwrap();
    let all: Vec<usize> = (0..607).collect();
    let stats = labels.stats(&all);
    for ((t, r1), s) in known.iter().zip(&stats.pairs) {
        assert_eq!(s.candidate, *t);
        assert!(
            (s.positive_rate - r1).abs() < 5e-5,
            "{t}: {} vs {r1}",
            s.positive_rate
        );
    }
    assert!((stats.base_recall_at_1 - 0.6787).abs() < 5e-5);
    assert!(
        (stats.pairs[4].alone_recall_at_1 - 0.4992).abs() < 5e-5,
        "HOG alone"
    );
    // Oracle, curation and unique solves as numpy computes them from the same files.
    assert!(
        (stats.oracle - 0.8978583196046128).abs() < 1e-9,
        "{}",
        stats.oracle
    );
    let unique: Vec<usize> = stats.pairs.iter().map(|p| p.unique_solves).collect();
    assert_eq!(unique, [1, 2, 2, 0, 3, 2, 2, 4, 4]);
    let splits = Splits::geographic(607, SplitParams::default().validate().unwrap());
    let t = labels.table_one(&splits);
    assert_eq!((t.all.train, t.all.val, t.all.test), (364, 121, 122));
    assert_eq!((t.curated.train, t.curated.val), (323, 115));
    // Curation keeps the queries some pair localises: the oracle's 545 of 607, less the
    // curated training and validation queries.
    assert_eq!(t.curated.test, 545 - 323 - 115);
}
