//! The repository's own manifests parse and validate, and broken manifests give clear errors.

use std::fs;
use std::path::Path;

use vpr_data::DatasetRole;
use vpr_project::Manifests;

fn repo_manifests() -> Manifests {
    Manifests::read(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data-manifests")).unwrap()
}

#[test]
fn repository_manifests_are_valid() {
    let m = repo_manifests();
    let names: Vec<_> = m.datasets().iter().map(|d| d.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "corridor",
            "gardens-point-thumbs",
            "sped-thumbs",
            "essex3in1-thumbs",
            "nordland-trimmed",
            "nordland-trimmed-all",
            "gardens-point-walking",
            "nordland",
            "pittsburgh",
            "sfu-mountain",
            "robotcar-night",
            "inria-holidays"
        ]
    );
    let e = m.experiment("vpr-bench-spedtest").unwrap();
    assert_eq!(e.base.name, "vpr-bench/NetVLAD");
    assert_eq!(e.candidates.len(), 9);
    assert_eq!(e.datasets[0].1, DatasetRole::Combined);
    assert_eq!(e.params.classifier.hidden, [32]);
    assert_eq!(e.params.classifier.dropout, 0.126450);
}

#[test]
fn broken_manifests_name_the_file_and_the_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data-manifests");
    fs::copy(src.join("techniques.toml"), dir.join("techniques.toml")).unwrap();
    let datasets = fs::read_to_string(src.join("datasets.toml")).unwrap();

    fs::write(
        dir.join("datasets.toml"),
        datasets.replace("n_refs = 111", "n_refs = 111\ncolour = 3"),
    )
    .unwrap();
    let msg = Manifests::read(dir).unwrap_err().to_string();
    assert!(
        msg.contains("datasets.toml: invalid manifest: unknown field `colour`"),
        "{msg}"
    );

    fs::write(
        dir.join("datasets.toml"),
        datasets.replace("b0fe2fb160a93552", "zz"),
    )
    .unwrap();
    let msg = Manifests::read(dir).unwrap_err().to_string();
    assert!(
        msg.ends_with("dataset `corridor`: checksum is not 64 hex digits"),
        "{msg}"
    );

    fs::write(
        dir.join("datasets.toml"),
        datasets.replace(
            "source = \"vpr-bench\", path = \"datasets/corridor\"",
            "source = \"vpr-benc\", path = \"datasets/corridor\"",
        ),
    )
    .unwrap();
    let msg = Manifests::read(dir).unwrap_err().to_string();
    assert!(
        msg.ends_with("dataset `corridor`: recipe names unknown source `vpr-benc`"),
        "{msg}"
    );

    let twice = datasets.clone() + &datasets[datasets.find("[[dataset]]").unwrap()..];
    fs::write(dir.join("datasets.toml"), twice).unwrap();
    let msg = Manifests::read(dir).unwrap_err().to_string();
    assert!(msg.ends_with("`corridor` is defined twice"), "{msg}");

    fs::write(dir.join("datasets.toml"), &datasets).unwrap();
    let m = Manifests::read(dir).unwrap();
    fs::create_dir(dir.join("experiments")).unwrap();
    let exp = dir.join("experiments/x.toml");
    fs::write(&exp, "name = 'x'\ndatasets = [{ name = 'sped-thumbs', role = 'combined' }]\nbase = 'vpr-bench/NetVLAD'\ncandidates = ['vpr-bench/NetVLAD']\n").unwrap();
    let msg = m.experiment("x").unwrap_err().to_string();
    assert!(
        msg.ends_with("the base `vpr-bench/NetVLAD` is also a candidate"),
        "{msg}"
    );
    fs::write(&exp, "name = 'x'\ndatasets = [{ name = 'tokyo', role = 'unseen' }]\nbase = 'a'\ncandidates = ['b']\n").unwrap();
    let msg = m.experiment("x").unwrap_err().to_string();
    assert!(
        msg.contains(": invalid manifest: unknown dataset `tokyo` (known: corridor, "),
        "{msg}"
    );
    fs::write(&exp, "name = 'x'\ndatasets = [{ name = 'corridor', role = 'sideways' }]\nbase = 'a'\ncandidates = ['b']\n").unwrap();
    let msg = m.experiment("x").unwrap_err().to_string();
    assert!(
        msg.contains("x.toml: invalid manifest: unknown variant `sideways`"),
        "{msg}"
    );
}
