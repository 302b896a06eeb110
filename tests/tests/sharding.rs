//! Sharded describing on the shared data: `vpr describe --shard i/n` then `vpr index merge` give
//! the bytes of the unsharded run (and of the descriptors `vpr similarity` stores) for n = 1, 3
//! and 7, for a native technique, an ONNX network (batches cut at shard and part boundaries) and
//! a learned DenseVLAD fitted once; shards refuse to learn and refuse folders of another
//! technique; a killed shard resumes from its finished parts; merge refuses missing, changed or
//! disagreeing shards and writes nothing then.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use vpr_tests::{fails, run_vpr, shared_dir, vpr_command};

/// The corridor dataset's folder.
fn corridor(shared: &Path) -> String {
    shared
        .join("datasets/corridor")
        .to_str()
        .unwrap()
        .to_owned()
}

/// `vpr describe` of one shard into `out`, in `cwd` (whose `artifacts/` is the store).
fn describe(cwd: &Path, dataset: &str, side: &str, technique: &[&str], shard: &str, out: &str) {
    let mut args = vec![
        "describe",
        "--dataset",
        dataset,
        "--side",
        side,
        "--shard",
        shard,
        "--out",
        out,
    ];
    args.extend_from_slice(technique);
    run_vpr(&args, cwd);
}

/// Describes `side` in `count` shards into `cwd/name`, merges them and returns the merged bytes.
fn sharded(
    cwd: &Path,
    dataset: &str,
    side: &str,
    technique: &[&str],
    count: usize,
    name: &str,
) -> Vec<u8> {
    for i in 0..count {
        describe(cwd, dataset, side, technique, &format!("{i}/{count}"), name);
    }
    let out = format!("{name}.npy");
    run_vpr(&["index", "merge", name, "--out", &out], cwd);
    fs::read(cwd.join(out)).unwrap()
}

/// The store's one file of `kind` (`ref-descriptors`, …) for `technique` on `dataset`.
fn stored(cwd: &Path, dataset: &str, technique: &str, kind: &str) -> PathBuf {
    let dir = cwd.join("artifacts").join(dataset).join(technique);
    let found: Vec<PathBuf> = fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_str().unwrap();
            name.starts_with(kind) && name.ends_with(".npy")
        })
        .collect();
    assert_eq!(found.len(), 1, "{kind} in {}: {found:?}", dir.display());
    found.into_iter().next().unwrap()
}

#[test]
fn sharded_describe_and_merge_equal_the_unsharded_run() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let cwd = tmp.path();
    let dataset = corridor(&shared);
    let hog = ["--technique", "hog-128"];
    let whole = sharded(cwd, &dataset, "ref", &hog, 1, "hog-1");
    for count in [3, 7] {
        let merged = sharded(cwd, &dataset, "ref", &hog, count, &format!("hog-{count}"));
        assert!(merged == whole, "{count} shards differ from one");
    }
    // The same bytes as the descriptors `vpr similarity` computes and stores.
    run_vpr(
        &[
            "similarity",
            "--dataset",
            &dataset,
            "--technique",
            "hog-128",
            "--out",
            "hog.npy",
        ],
        cwd,
    );
    assert!(fs::read(stored(cwd, "corridor", "hog-128", "ref-descriptors")).unwrap() == whole);
    let record: serde_json::Value =
        serde_json::from_slice(&fs::read(cwd.join("hog-7.npy.json")).unwrap()).unwrap();
    assert_eq!(record["technique"], "hog-128");
    assert_eq!(record["side"], "ref");
    assert_eq!(record["shard"], serde_json::json!([0, 7]));
    assert_eq!(record["rows"], serde_json::json!([0, 111]));
    assert_eq!(record["fingerprint"]["params"]["size"], 128);

    // An ONNX network described in batches of 8, cut at shards of 15–16 and parts of 5 images.
    let resnet = ["--technique", "resnet-s2", "--part-rows", "5"];
    let whole = sharded(cwd, &dataset, "query", &resnet[..2], 1, "resnet-1");
    assert!(sharded(cwd, &dataset, "query", &resnet, 7, "resnet-7") == whole);
    assert!(sharded(cwd, &dataset, "query", &resnet, 3, "resnet-3") == whole);

    // A shard of another technique, parameters or side is refused in a folder of hog-128's,
    // naming the field that differs.
    let err = fails(
        &[
            "describe",
            "--dataset",
            &dataset,
            "--side",
            "ref",
            "--technique",
            "hog-128",
            "--set",
            "size=64",
            "--shard",
            "1/3",
            "--out",
            "hog-3",
        ],
        cwd,
    );
    assert!(err.contains("fingerprint.params.size differs"), "{err}");
    let err = fails(
        &[
            "describe",
            "--dataset",
            &dataset,
            "--side",
            "query",
            "--technique",
            "hog-128",
            "--shard",
            "1/3",
            "--out",
            "hog-3",
        ],
        cwd,
    );
    assert!(
        err.contains("side differs") && err.contains("ref against query"),
        "{err}"
    );
    let err = fails(
        &[
            "describe",
            "--dataset",
            &dataset,
            "--side",
            "ref",
            "--technique",
            "hog-128",
            "--shard",
            "1/4",
            "--out",
            "hog-3",
        ],
        cwd,
    );
    assert!(
        err.contains("shard count differs") && err.contains("3 against 4"),
        "{err}"
    );
}

/// The arguments as `&str`s.
fn as_str(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

/// DenseVLAD small enough to learn in seconds on corridor.
const DENSEVLAD: [&str; 10] = [
    "--technique",
    "densevlad-128",
    "--set",
    "words=16",
    "--set",
    "kmeans_iterations=5",
    "--set",
    "training_descriptors=5000",
    "--set",
    "pca_dims=32",
];

#[test]
fn a_learned_technique_is_fitted_once_and_its_shards_never_learn() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let cwd = tmp.path();
    let dataset = corridor(&shared);
    let describe_args = |shard: &str, out: &str| -> Vec<String> {
        let mut args: Vec<String> = ["describe", "--dataset", &dataset, "--side", "ref"]
            .map(String::from)
            .to_vec();
        args.extend(DENSEVLAD.map(String::from));
        args.extend(["--shard", shard, "--out", out].map(String::from));
        args
    };

    // Before the fit a shard refuses, rather than learn a vocabulary of its own.
    let err = fails(&as_str(&describe_args("1/3", "dv-3")), cwd);
    assert!(
        err.contains("its vocabulary is not in the artifact store, and a shard never learns"),
        "{err}"
    );
    assert!(!cwd.join("dv-3").exists());
    let mut fit: Vec<&str> = vec!["describe", "--dataset", &dataset, "--side", "ref"];
    fit.extend_from_slice(&DENSEVLAD);
    fit.push("--fit-only");
    run_vpr(&fit, cwd);
    for i in 0..3 {
        run_vpr(&as_str(&describe_args(&format!("{i}/3"), "dv-3")), cwd);
    }
    run_vpr(&as_str(&describe_args("0/1", "dv-1")), cwd);
    for name in ["dv-1", "dv-3"] {
        run_vpr(
            &["index", "merge", name, "--out", &format!("{name}.npy")],
            cwd,
        );
    }
    let whole = fs::read(cwd.join("dv-1.npy")).unwrap();
    assert!(fs::read(cwd.join("dv-3.npy")).unwrap() == whole);
    let record: serde_json::Value =
        serde_json::from_slice(&fs::read(cwd.join("dv-3.npy.json")).unwrap()).unwrap();
    let vocabulary = record["fingerprint"]["vocabulary"].as_str().unwrap();
    assert_eq!(vocabulary.len(), 64, "{record}");
    assert_eq!(record["dim"], 32);

    // A shard whose learned state differs (its record's PCA checksum) is refused by the merge,
    // which names it and writes nothing.
    let shard = cwd.join("dv-3/shard-00001-of-00003.json");
    let text = fs::read_to_string(&shard).unwrap();
    let pca = record["fingerprint"]["pca"].as_str().unwrap();
    fs::write(&shard, text.replace(pca, &"0".repeat(64))).unwrap();
    let before = fs::read(cwd.join("dv-3.npy")).unwrap();
    let err = fails(&["index", "merge", "dv-3", "--out", "dv-3.npy"], cwd);
    assert!(
        err.contains("shard-00001-of-00003.json: fingerprint.pca differs"),
        "{err}"
    );
    assert!(fs::read(cwd.join("dv-3.npy")).unwrap() == before);
    fs::write(&shard, text).unwrap();

    // A shard's bytes changed after its record: refused by its sha256, nothing written.
    let npy = cwd.join("dv-3/shard-00002-of-00003.npy");
    let mut bytes = fs::read(&npy).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    fs::write(&npy, &bytes).unwrap();
    let err = fails(&["index", "merge", "dv-3", "--out", "dv-3.npy"], cwd);
    assert!(
        err.contains("shard-00002-of-00003.npy: expected the bytes its record's sha256 names"),
        "{err}"
    );
    assert!(fs::read(cwd.join("dv-3.npy")).unwrap() == before);

    // A missing shard is named.
    fs::remove_file(&npy).unwrap();
    fs::remove_file(npy.with_extension("json")).unwrap();
    let err = fails(&["index", "merge", "dv-3", "--out", "dv-3.npy"], cwd);
    assert!(err.contains("shard 2 of 3 not described"), "{err}");
    // Run again, the shard is described once more and the merge is whole again.
    run_vpr(&as_str(&describe_args("2/3", "dv-3")), cwd);
    run_vpr(&["index", "merge", "dv-3", "--out", "dv-3.npy"], cwd);
    assert!(fs::read(cwd.join("dv-3.npy")).unwrap() == whole);
    // The merge never writes over a shard it reads.
    let err = fails(
        &[
            "index",
            "merge",
            "dv-3",
            "--out",
            "dv-3/shard-00000-of-00003.npy",
        ],
        cwd,
    );
    assert!(err.contains("is also an input of this command"), "{err}");
}

#[test]
fn a_killed_shard_resumes_from_its_finished_parts() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let cwd = tmp.path();
    let dataset = corridor(&shared);
    let mut args: Vec<&str> = vec!["describe", "--dataset", &dataset, "--side", "query"];
    args.extend_from_slice(&["--technique", "cohog", "--part-rows", "4"]);
    let whole = {
        let mut a = args.clone();
        a.extend_from_slice(&["--out", "whole"]);
        run_vpr(&a, cwd);
        run_vpr(&["index", "merge", "whole", "--out", "whole.npy"], cwd);
        fs::read(cwd.join("whole.npy")).unwrap()
    };
    args.extend_from_slice(&["--shard", "1/2", "--out", "halves"]);
    let parts = cwd.join("halves/.shard-00001-of-00002.parts");
    let mut child = vpr_command(&args, cwd).spawn().unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    let finished_parts = || {
        fs::read_dir(&parts).map_or(0, |d| {
            d.filter(|e| {
                e.as_ref()
                    .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "json"))
            })
            .count()
        })
    };
    while finished_parts() < 2 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the shard ended before it was killed"
        );
        assert!(Instant::now() < deadline, "no parts after 120 s");
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!cwd.join("halves/shard-00001-of-00002.json").exists());
    let out = run_vpr(&args, cwd);
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        said.contains("resumed, ") && said.contains("images kept from an interrupted run"),
        "{said}"
    );
    assert!(
        !parts.exists(),
        "the parts folder is removed once the shard is whole"
    );
    // Run again when complete, nothing runs.
    let said = String::from_utf8_lossy(&run_vpr(&args, cwd).stderr).into_owned();
    assert!(said.contains("already described"), "{said}");
    args.truncate(args.len() - 4);
    args.extend_from_slice(&["--shard", "0/2", "--out", "halves"]);
    run_vpr(&args, cwd);
    run_vpr(&["index", "merge", "halves", "--out", "halves.npy"], cwd);
    assert!(fs::read(cwd.join("halves.npy")).unwrap() == whole);
}
