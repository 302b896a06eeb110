//! The figures: both files written, the PNG's size and colours, the SVG's labels, byte-identical
//! renders, and errors for bad input.
#![cfg(feature = "figures")]

use std::path::Path;

use vpr_eval::figures::{FAILURE_COLOUR, SIZE, SUCCESS_COLOUR, candidate_colour};
use vpr_eval::{DatasetSpan, EvalError, choice_per_query, selection_share, success_strips};

const DATASETS: [DatasetSpan<'static>; 3] = [
    DatasetSpan {
        name: "SPEDTEST",
        queries: 40,
    },
    DatasetSpan {
        name: "Nordland",
        queries: 80,
    },
    DatasetSpan {
        name: "Corridor",
        queries: 20,
    },
];
const CANDIDATES: [&str; 3] = ["NetVLAD + HOG", "CoHOG + CALC", "AlexNet + AMOSNet"];

/// Choices whose shares are known: SPEDTEST 3/4 candidate 0, 1/4 candidate 1; Nordland all 2;
/// Corridor half 0, half 2.
fn choices() -> Vec<usize> {
    let mut c = Vec::new();
    c.extend((0..40).map(|q| usize::from(q % 4 == 3)));
    c.extend(std::iter::repeat_n(2, 80));
    c.extend((0..20).map(|q| if q < 10 { 0 } else { 2 }));
    c
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Decodes `STEM.png`, checks its size and returns how many pixels have each colour.
fn pixel_counts(stem: &Path, colours: &[(u8, u8, u8)]) -> (Vec<usize>, usize) {
    let img = vpr_data::dataset::load_image(&stem.with_extension("png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(img.dimensions(), SIZE);
    let mut counts = vec![0; colours.len()];
    // Anti-aliased glyph edges are greys strictly between black and white.
    let mut greys = 0;
    for p in img.pixels() {
        let [r, g, b] = p.0;
        if let Some(i) = colours.iter().position(|&c| c == (r, g, b)) {
            counts[i] += 1;
        }
        if r == g && g == b && r > 0 && r < 255 {
            greys += 1;
        }
    }
    (counts, greys)
}

fn assert_svg_has(stem: &Path, labels: &[&str]) {
    let svg = String::from_utf8(read(&stem.with_extension("svg"))).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..40.min(svg.len())]);
    for label in labels {
        assert!(
            svg.contains(&format!("\n{label}\n</text>")),
            "svg lacks {label}"
        );
    }
}

/// Renders twice into different folders and checks the files are byte-identical.
fn assert_deterministic(render: impl Fn(&Path)) {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    render(&a.path().join("fig"));
    render(&b.path().join("fig"));
    for ext in ["png", "svg"] {
        let name = format!("fig.{ext}");
        assert!(
            read(&a.path().join(&name)) == read(&b.path().join(&name)),
            "{name} differs"
        );
    }
}

#[test]
fn selection_share_stacks_each_datasets_shares() {
    let dir = tempfile::tempdir().unwrap();
    let stem = dir.path().join("selection");
    selection_share(&stem, &DATASETS, &CANDIDATES, &choices()).unwrap();
    let colours: Vec<_> = (0..3).map(candidate_colour).collect();
    let (counts, greys) = pixel_counts(&stem, &colours);
    // Bars are equally wide and equally tall in total: candidate 0 has 3/4 + 1/2 of a bar,
    // candidate 1 has 1/4, candidate 2 has 1 + 1/2; the legend adds a small square each.
    let bar = (counts.iter().sum::<usize>()) as f64 / 3.0;
    let expected = [1.25, 0.25, 1.5];
    for (c, &share) in expected.iter().enumerate() {
        let got = counts[c] as f64 / bar;
        assert!(
            (got - share).abs() < 0.03,
            "candidate {c}: {got} bars, expected {share}"
        );
    }
    assert!(greys > 500, "no anti-aliased text: {greys} grey pixels");
    assert_svg_has(&stem, &CANDIDATES);
    assert_svg_has(&stem, &["SPEDTEST", "Nordland", "Corridor"]);
    assert_deterministic(|s| selection_share(s, &DATASETS, &CANDIDATES, &choices()).unwrap());
}

#[test]
fn choice_per_query_marks_each_query_in_its_candidates_row() {
    let dir = tempfile::tempdir().unwrap();
    let stem = dir.path().join("choices");
    choice_per_query(&stem, &DATASETS, &CANDIDATES, &choices()).unwrap();
    let colours: Vec<_> = (0..3).map(candidate_colour).collect();
    let (counts, greys) = pixel_counts(&stem, &colours);
    // Rows are equally tall and queries equally wide: 40 queries chose 0, 10 chose 1, 90 chose 2.
    let per_query = counts.iter().sum::<usize>() as f64 / 140.0;
    for (c, queries) in [40.0, 10.0, 90.0].into_iter().enumerate() {
        let got = counts[c] as f64 / per_query;
        assert!(
            (got - queries).abs() < 2.0,
            "candidate {c}: {got} queries, expected {queries}"
        );
    }
    assert!(greys > 500);
    assert_svg_has(&stem, &CANDIDATES);
    assert_svg_has(&stem, &["SPEDTEST", "Nordland", "Corridor"]);
    assert_deterministic(|s| choice_per_query(s, &DATASETS, &CANDIDATES, &choices()).unwrap());
}

#[test]
fn success_strips_colour_successes_and_failures() {
    let ours: Vec<bool> = (0..140).map(|q| q % 5 != 0).collect();
    let pair: Vec<bool> = (0..140).map(|q| q < 70).collect();
    let strategies = ["ours", "best average pair"];
    let success = vec![ours, pair];
    let dir = tempfile::tempdir().unwrap();
    let stem = dir.path().join("strips");
    success_strips(&stem, &DATASETS, &strategies, &success).unwrap();
    let (counts, greys) = pixel_counts(&stem, &[SUCCESS_COLOUR, FAILURE_COLOUR]);
    // 112 + 70 successes and 28 + 70 failures over two strips of 140 queries.
    let per_query = (counts[0] + counts[1]) as f64 / 280.0;
    assert!(
        (counts[0] as f64 / per_query - 182.0).abs() < 3.0,
        "{counts:?}"
    );
    assert!(greys > 500);
    assert_svg_has(
        &stem,
        &["ours", "best average pair", "localised", "not localised"],
    );
    assert_svg_has(&stem, &["SPEDTEST", "Nordland", "Corridor"]);
    assert_deterministic(|s| success_strips(s, &DATASETS, &strategies, &success).unwrap());
}

#[test]
fn bad_input_is_an_error_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let stem = dir.path().join("bad");
    let reason = |e: EvalError| match e {
        EvalError::Figure { reason, .. } => reason,
        other => panic!("unexpected error {other}"),
    };
    let short = &choices()[..139];
    assert_eq!(
        reason(selection_share(&stem, &DATASETS, &CANDIDATES, short).unwrap_err()),
        "139 choices but the datasets hold 140 queries"
    );
    let mut wrong = choices();
    wrong[5] = 3;
    assert_eq!(
        reason(choice_per_query(&stem, &DATASETS, &CANDIDATES, &wrong).unwrap_err()),
        "query 5 chose candidate 3 of 3"
    );
    assert_eq!(
        reason(selection_share(&stem, &[], &CANDIDATES, &[]).unwrap_err()),
        "no dataset to draw"
    );
    assert_eq!(
        reason(choice_per_query(&stem, &DATASETS, &[], &choices()).unwrap_err()),
        "no candidate to draw"
    );
    let empty = [DatasetSpan {
        name: "Empty",
        queries: 0,
    }];
    assert_eq!(
        reason(selection_share(&stem, &empty, &CANDIDATES, &[]).unwrap_err()),
        "dataset Empty has no query"
    );
    assert_eq!(
        reason(success_strips(&stem, &DATASETS, &["a", "b"], &[vec![true; 140]]).unwrap_err()),
        "1 rows of success for 2 strategies"
    );
    let e = success_strips(&stem, &DATASETS, &["a"], &[vec![true; 3]]).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "cannot draw figure {}: strategy a has 3 outcomes but the datasets hold 140 queries",
            stem.display()
        )
    );
    assert_eq!(
        reason(success_strips(&stem, &DATASETS, &[], &[]).unwrap_err()),
        "no strategy to draw"
    );
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn a_dot_in_the_stem_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let stem = dir.path().join("fig.4");
    selection_share(&stem, &DATASETS, &CANDIDATES, &choices()).unwrap();
    assert!(dir.path().join("fig.4.png").is_file());
    assert!(dir.path().join("fig.4.svg").is_file());
}
