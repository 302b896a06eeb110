//! Recall@N and VPR-Bench's precision–recall figures with VPR_Tutorial's soft ground truth,
//! against the plain-numpy reference of `tests/fixtures/metrics/generate.py`, read from the
//! `.npz` archives numpy wrote (stored and deflated).

use std::path::PathBuf;

use vpr_data::npz::read_hard_soft;
use vpr_eval::metrics::evaluate;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/metrics")
}

/// The generator's figures for one evaluation.
fn expected(key: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json[key].clone()
}

fn check(got: &serde_json::Value, want: &serde_json::Value) {
    for (key, w) in want.as_object().unwrap() {
        let g = &got[key];
        match (g.as_f64(), w.as_f64()) {
            (Some(g), Some(w)) => assert!((g - w).abs() <= 1e-12, "{key}: {g} vs {w}"),
            _ => panic!("{key}: {g} vs {w}"),
        }
    }
}

#[test]
fn hard_and_soft_figures_equal_numpy_from_both_archives() {
    let similarity = vpr_data::npy::read_matrix_f32(&fixtures().join("similarity.npy")).unwrap();
    for archive in ["gt.npz", "gt_compressed.npz"] {
        let gt = read_hard_soft(&fixtures().join(archive), 40, 30).unwrap();
        assert_eq!(gt.hard.n_queries(), 30, "{archive}");
        let soft = gt.soft.as_ref().expect("the fixture has GTsoft");
        let ns = [1, 2, 5, 10];
        let hard = evaluate(similarity.view(), &gt.hard, None, &ns).unwrap();
        check(&serde_json::to_value(&hard).unwrap(), &expected("hard"));
        let both = evaluate(similarity.view(), &gt.hard, Some(soft), &ns).unwrap();
        check(
            &serde_json::to_value(&both).unwrap(),
            &expected("hard_and_soft"),
        );
        // The soft ground truth only ever helps: a left-out reference was a false positive.
        assert!(
            both.recall
                .iter()
                .zip(&hard.recall)
                .all(|(b, h)| b.1 >= h.1)
        );
    }
}

#[test]
fn rows_equal_the_generator_s() {
    let gt = read_hard_soft(&fixtures().join("gt.npz"), 40, 30).unwrap();
    // Another shape than the matrix's is refused before any data is read.
    let e = read_hard_soft(&fixtures().join("gt.npz"), 30, 40)
        .unwrap_err()
        .to_string();
    assert!(
        e.ends_with(
            "gt.npz:GThard: array of shape [40, 30], expected 30 references × 40 queries, \
             the similarity matrix's (transposed)"
        ),
        "{e}"
    );
    let rows = expected("hard_rows");
    for (q, row) in rows.as_array().unwrap().iter().enumerate() {
        let want: Vec<usize> = row
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(gt.hard.correct(q), want.as_slice(), "query {q}");
    }
    assert!(gt.hard.correct(7).is_empty() && gt.hard.correct(21).is_empty());
}

#[test]
fn bad_archives_name_the_file_and_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let not_zip = dir.path().join("gt.npz");
    std::fs::write(&not_zip, b"not a zip").unwrap();
    let e = read_hard_soft(&not_zip, 3, 3).unwrap_err().to_string();
    assert!(
        e.starts_with(&format!("{}: not a usable .npz archive", not_zip.display())),
        "{e}"
    );
    // A zip without GThard names what it holds.
    let other = dir.path().join("other.npz");
    let mut zip = zip::ZipWriter::new(std::fs::File::create(&other).unwrap());
    zip.start_file("S.npy", zip::write::SimpleFileOptions::default())
        .unwrap();
    std::io::Write::write_all(&mut zip, &vpr_data::npy::f32_matrix_header(0, 0)).unwrap();
    zip.finish().unwrap();
    let e = read_hard_soft(&other, 3, 3).unwrap_err().to_string();
    assert!(e.ends_with("no GThard array (members: S.npy)"), "{e}");
}
