//! The database round trip and its refusals, and the localiser on synthetic images: two SAD
//! variants as base and candidate, a classifier with seeded weights.

use image::{DynamicImage, GrayImage, Luma};
use ndarray::{Array1, Array2, Axis};
use vpr_classifier::{Classifier, Difference, Layer, ModelConfig, Pca};
use vpr_descriptors::Technique;
use vpr_descriptors::sad::{Sad, SadParams};
use vpr_localize::{Database, Localizer, Provenance, References};

/// A 64×32 image of a few bright bars whose places depend on `seed`.
fn image(seed: u32) -> DynamicImage {
    DynamicImage::ImageLuma8(GrayImage::from_fn(64, 32, |x, y| {
        let v = (x * 7 + y * 3 + seed * 37) % 97;
        Luma([if (x + seed * 5) % 11 < 3 {
            250
        } else {
            v as u8
        }])
    }))
}

fn sad(patch: u32) -> Sad {
    SadParams {
        patch,
        ..SadParams::default()
    }
    .validate()
    .unwrap()
}

fn describe(t: &dyn Technique, images: &[DynamicImage]) -> Array2<f32> {
    let rows: Vec<Array1<f32>> = images
        .iter()
        .map(|i| Array1::from(t.describe(i).unwrap()))
        .collect();
    ndarray::stack(Axis(0), &rows.iter().map(|r| r.view()).collect::<Vec<_>>()).unwrap()
}

fn provenance() -> Provenance {
    Provenance {
        experiment: "synthetic".into(),
        dataset: "bars".into(),
        dataset_checksum: "0".into(),
        base: "base".into(),
        features: "base".into(),
        candidates: vec!["candidate".into()],
        static_pair: "candidate".into(),
    }
}

struct Fixture {
    dir: tempfile::TempDir,
    base: Sad,
    candidate: Sad,
    refs: Vec<DynamicImage>,
}

fn fixture() -> Fixture {
    let (base, candidate) = (sad(8), sad(4));
    let refs: Vec<DynamicImage> = (0..12).map(image).collect();
    let described = [describe(&base, &refs), describe(&candidate, &refs)];
    let pca = Pca::fit(described[0].view(), 4, 0).unwrap();
    let config = ModelConfig {
        base: "base".into(),
        candidates: vec!["candidate".into()],
        none_class: false,
        hidden: vec![3],
        dropout: 0.0,
        difference: Difference::QueryMinusRef,
    };
    let layers = vec![
        Layer {
            weight: Array2::from_shape_fn((3, 4), |(i, j)| (i as f32 - j as f32) * 0.1),
            bias: Array1::zeros(3),
        },
        Layer {
            weight: Array2::from_elem((1, 3), 0.5),
            bias: Array1::zeros(1),
        },
    ];
    let model = Classifier::new(config, pca, layers)
        .unwrap()
        .to_bytes()
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let records = [
        References {
            name: "base",
            fingerprint: base.fingerprint(),
            descriptors: described[0].view(),
        },
        References {
            name: "candidate",
            fingerprint: candidate.fingerprint(),
            descriptors: described[1].view(),
        },
    ];
    Database::write(dir.path(), provenance(), &records, &model).unwrap();
    Fixture {
        dir,
        base,
        candidate,
        refs,
    }
}

/// The fixture's database as stored: the base's and the candidate's references and the model.
fn read_back(f: &Fixture) -> (Array2<f32>, Array2<f32>, Vec<u8>) {
    let db = Database::open(f.dir.path()).unwrap();
    (
        db.refs("base").unwrap().to_owned(),
        db.refs("candidate").unwrap().to_owned(),
        std::fs::read(f.dir.path().join("model.safetensors")).unwrap(),
    )
}

/// The fixture's two techniques with the given references, as `Database::write` takes them.
fn records<'a>(
    f: &Fixture,
    base: &'a Array2<f32>,
    candidate: &'a Array2<f32>,
) -> [References<'a>; 2] {
    [
        References {
            name: "base",
            fingerprint: f.base.fingerprint(),
            descriptors: base.view(),
        },
        References {
            name: "candidate",
            fingerprint: f.candidate.fingerprint(),
            descriptors: candidate.view(),
        },
    ]
}

#[test]
fn a_reference_localises_to_itself_under_every_strategy() {
    let f = fixture();
    let db = Database::open(f.dir.path()).unwrap();
    assert_eq!(db.index.n_refs, 12);
    assert_eq!(db.refs("candidate").unwrap().dim(), (12, 64 * 32));
    let (base, candidate): (&dyn Technique, &dyn Technique) = (&f.base, &f.candidate);
    let localizer = Localizer::new(&db, |name| match name {
        "base" => Some(base),
        "candidate" => Some(candidate),
        _ => None,
    })
    .unwrap();
    for r in [0, 5, 11] {
        let image = &f.refs[r];
        let ours = localizer.localize(image, 3).unwrap();
        assert_eq!(ours.chosen.as_deref(), Some("candidate"));
        assert_eq!(ours.top.len(), 3);
        assert_eq!(ours.top[0].ref_idx, r);
        // Both techniques score the identical image best, so the fused score is 1 + 1.
        assert_eq!(ours.top[0].score, 2.0);
        assert!(ours.top[1].score <= ours.top[0].score);
        assert_eq!(
            localizer.static_pair(image, 0, 1).unwrap().top[0].ref_idx,
            r
        );
        let brute = localizer.brute_force(image, 1).unwrap();
        assert_eq!((brute.top[0].ref_idx, brute.chosen), (r, None));
        assert!(ours.times.total_ms() > 0.0);
    }
    assert!(localizer.static_pair(&f.refs[0], 1, 1).is_err());
}

#[test]
fn an_unchanged_database_is_not_rewritten() {
    let f = fixture();
    let index = f.dir.path().join("index.json");
    let before = std::fs::metadata(&index).unwrap().modified().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    let (base, candidate, model) = read_back(&f);
    let records = records(&f, &base, &candidate);
    Database::write(f.dir.path(), provenance(), &records, &model).unwrap();
    assert_eq!(
        std::fs::metadata(&index).unwrap().modified().unwrap(),
        before
    );
}

#[test]
fn a_folder_holding_other_files_is_not_written_into() {
    let f = fixture();
    let (base, candidate, model) = read_back(&f);
    let records = records(&f, &base, &candidate);
    // Someone else's folder with an index.json of its own: left exactly as it was.
    let other = tempfile::tempdir().unwrap();
    std::fs::write(other.path().join("index.json"), "{\"site\": true}").unwrap();
    std::fs::write(other.path().join("README.md"), "mine").unwrap();
    let err = Database::write(other.path(), provenance(), &records, &model).unwrap_err();
    assert!(err.to_string().contains("`README.md`"), "{err}");
    assert_eq!(
        std::fs::read_to_string(other.path().join("index.json")).unwrap(),
        "{\"site\": true}"
    );
    assert_eq!(std::fs::read_dir(other.path()).unwrap().count(), 2);
    // A database interrupted before its index was written is written again.
    std::fs::remove_file(f.dir.path().join("index.json")).unwrap();
    Database::write(f.dir.path(), provenance(), &records, &model).unwrap();
    assert!(Database::open(f.dir.path()).is_ok());
}

#[test]
fn changed_or_missing_files_and_other_techniques_are_refused() {
    let f = fixture();
    // A technique with other parameters than the database was built with.
    let db = Database::open(f.dir.path()).unwrap();
    let other = sad(16);
    let candidate: &dyn Technique = &f.candidate;
    let err = Localizer::new(&db, |name| match name {
        "base" => Some(&other as &dyn Technique),
        "candidate" => Some(candidate),
        _ => None,
    })
    .err()
    .unwrap()
    .to_string();
    assert!(
        err.starts_with("technique `base` its parameters or code differ"),
        "{err}"
    );
    let err = Localizer::new(&db, |_| None).err().unwrap().to_string();
    assert_eq!(err, "technique `base` not given");

    // A reference file whose bytes changed.
    let refs = f.dir.path().join("refs-candidate.npy");
    let mut bytes = std::fs::read(&refs).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&refs, bytes).unwrap();
    let err = Database::open(f.dir.path()).unwrap_err().to_string();
    assert!(err.contains("refs-candidate.npy: sha256 "), "{err}");
    assert!(
        err.ends_with("the database is incomplete or changed, rebuild it"),
        "{err}"
    );

    // No index at all.
    std::fs::remove_file(f.dir.path().join("index.json")).unwrap();
    let err = Database::open(f.dir.path()).unwrap_err().to_string();
    assert!(
        err.ends_with(
            "index.json: missing: not a database folder (build one with `vpr index build`)"
        ),
        "{err}"
    );
}
