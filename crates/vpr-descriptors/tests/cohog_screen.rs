//! CoHOG's screened kernel on real descriptors: on every shared dataset the similarity matrix
//! of `cohog-128` (the experiments' CoHOG) equals the exact product's pair by pair, bit for
//! bit, so every argmax and Recall@1 is the exact kernel's; and so does a block of corridor at
//! the full 961 regions. The kernel in use is reported (AMX where the processor has it).
//!
//! Needs the shared datasets (`vpr_data::testing::shared_dir`): outside CI their absence skips
//! the test, saying so; under CI it fails.

use ndarray::Array2;
use vpr_data::{Dataset, Gaps};
use vpr_descriptors::cohog::screen::Kernel;
use vpr_descriptors::cohog::{CoHog, CoHogParams, PreparedRegions, good_regions, match_pair};
use vpr_descriptors::{Technique, describe_all};

type BoxError = Box<dyn std::error::Error + Send + Sync>;

const DATASETS: [&str; 5] = [
    "corridor",
    "gardens-point-thumbs",
    "nordland-trimmed",
    "sped-thumbs",
    "essex3in1-thumbs",
];

fn describe(
    t: &CoHog,
    ds: &Dataset,
    n_queries: usize,
    n_refs: usize,
) -> (Array2<f32>, Array2<f32>) {
    let q = describe_all(
        t,
        n_queries,
        |i| ds.load_query(i).map_err(BoxError::from),
        &|| {},
    );
    let r = describe_all(
        t,
        n_refs,
        |i| ds.load_ref(i).map_err(BoxError::from),
        &|| {},
    );
    (q.unwrap(), r.unwrap())
}

/// The exact kernel's matrix: `match_pair` of every pair.
fn exact(t: &CoHog, q: &Array2<f32>, r: &Array2<f32>) -> Array2<f32> {
    Array2::from_shape_fn((q.nrows(), r.nrows()), |(i, j)| {
        let (regions, goodness) = t.split_row(q.row(i).to_slice().unwrap());
        let good = good_regions(regions, goodness);
        match_pair(good.view(), t.split_row(r.row(j).to_slice().unwrap()).0)
    })
}

fn check(t: &CoHog, name: &str, q: &Array2<f32>, r: &Array2<f32>) {
    let fast = t.similarity(q.view(), r.view()).unwrap();
    let reference = exact(t, q, r);
    let differing = fast
        .iter()
        .zip(&reference)
        .filter(|(a, b)| a.to_bits() != b.to_bits())
        .count();
    assert_eq!(
        differing, 0,
        "{name}: {differing} scores differ from the exact kernel's"
    );
}

#[test]
fn screened_matrices_are_the_exact_ones_on_every_dataset() {
    let Some(shared) = vpr_data::testing::shared_dir() else {
        return;
    };
    let t = CoHogParams {
        size: 128,
        ..CoHogParams::default()
    }
    .validate()
    .unwrap();
    let zeros = Array2::<f32>::zeros((49, 32));
    let probe = PreparedRegions::new(zeros.view());
    println!("kernel: {:?}", probe.kernel());
    assert_eq!(
        probe.kernel() == Kernel::Amx,
        vpr_descriptors::nearest::amx_available()
    );
    for name in DATASETS {
        // gardens-point-thumbs lists references past its last (the manifest allows gaps).
        let ds = Dataset::open_with(&shared.join("datasets").join(name), Gaps::Allow).unwrap();
        let (q, r) = describe(&t, &ds, ds.n_queries(), ds.n_refs());
        check(&t, name, &q, &r);
    }
    // The full grid, 961 regions a row, on a block of corridor.
    let full = CoHogParams::default().validate().unwrap();
    let ds = Dataset::open(&shared.join("datasets/corridor")).unwrap();
    let (q, r) = describe(&full, &ds, 12, 12);
    check(&full, "corridor at 512", &q, &r);
}
