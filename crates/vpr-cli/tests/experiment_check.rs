//! The preflight through the real `vpr` binary: `vpr experiment check` lists every dataset
//! folder and model file an experiment lacks, with where it goes, and exits 1; a technique
//! whose model file is absent fails with the same clear line, and nothing else is affected.

use std::path::Path;
use std::process::{Command, Output};

use vpr_data::testing::shared_dir;

/// Runs `vpr` in `cwd` with a fresh toolkit cache `cache` and no user settings.
fn vpr(args: &[&str], cwd: &Path, cache: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vpr"))
        .args(args)
        .current_dir(cwd)
        .env("VPR_CACHE", cache)
        .env_remove("VPR_PAPER_MODELS")
        .env_remove("VPR_DATA_ROOT")
        .env_remove("VPR_DATA_MIRROR")
        .env_remove("VPR_MANIFESTS")
        .output()
        .expect("vpr runs")
}

const ARCHIVE: &str = "https://surfdrive.surf.nl/files/index.php/s/sbZRXzYe3l0v67W";

#[test]
fn paper_check_lists_every_missing_dataset_and_model() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, cache) = (tmp.path().join("data"), tmp.path().join("cache"));
    let out = vpr(
        &[
            "--data-root",
            data.to_str().unwrap(),
            "experiment",
            "check",
            "--experiment",
            "paper",
        ],
        tmp.path(),
        &cache,
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stderr.contains("error: experiment `paper` is not ready: 13 things missing"),
        "{stderr}"
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 13, "{stdout}");
    assert!(lines.iter().all(|l| l.starts_with("missing: ")), "{stdout}");
    let folders = [
        ("gardens-point-walking", "GardensPointWalking"),
        ("nordland", "Nordland"),
        ("pittsburgh", "Pittsburgh"),
        ("sfu-mountain", "sfu-mountain"),
        ("robotcar-night", "robotcar-night"),
        ("inria-holidays", "inria_holidays"),
    ];
    for (line, (name, folder)) in lines.iter().zip(folders) {
        let head = format!(
            "missing: dataset `{name}`: {} is missing: ",
            data.join(folder).display()
        );
        assert!(line.starts_with(&head), "{line}");
    }
    assert_eq!(
        lines[2],
        format!(
            "missing: dataset `pittsburgh`: {} is missing: get VPR-Bench's Pittsburgh from the VPR-Bench datasets archive ({ARCHIVE}, linked from github.com/MubarizZaffar/VPR-Bench) and put its query/, ref/ and ground_truth_new.npy there",
            data.join("Pittsburgh").display()
        )
    );
    assert!(lines[3].contains("http://autonomy.cs.sfu.ca/sfu-mountain-dataset/"));
    assert!(lines[4].contains("https://robotcar-dataset.robots.ox.ac.uk/"));
    let models = [
        ("netvlad", "netvlad.onnx"),
        ("regionvlad-conv3", "alexnet-places365.onnx"),
        ("alexnet-conv3", "alexnet.onnx"),
        ("amosnet-conv5", "amosnet.onnx"),
        ("hybridnet-conv5", "hybridnet.onnx"),
        ("calc", "calc.onnx"),
        ("ap-gem-r101", "ap-gem-r101.onnx"),
    ];
    for (line, (name, file)) in lines[6..].iter().zip(models) {
        let head = format!(
            "missing: technique `{name}`: model file {} is missing: ",
            cache.join("models/paper").join(file).display()
        );
        assert!(line.starts_with(&head), "{line}");
        assert!(
            line.ends_with(
                "and put it there, or set VPR_PAPER_MODELS (see data-manifests/techniques-paper.toml)"
            ),
            "{line}"
        );
    }
    // HOG and CoHOG are native: they need no file, so they are not listed.
    assert!(!stdout.contains("`hog`") && !stdout.contains("`cohog`"));

    // VPR_PAPER_MODELS moves the models; a dataset put in place drops off the list.
    let models = tmp.path().join("my-models");
    std::fs::create_dir_all(&models).unwrap();
    std::fs::write(models.join("calc.onnx"), b"an export").unwrap();
    for sub in ["query", "ref"] {
        std::fs::create_dir_all(data.join("Nordland").join(sub)).unwrap();
    }
    std::fs::write(data.join("Nordland/ground_truth_new.npy"), b"").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_vpr"))
        .args(["--data-root", data.to_str().unwrap()])
        .args(["experiment", "check", "--experiment", "paper"])
        .current_dir(tmp.path())
        .env("VPR_CACHE", &cache)
        .env("VPR_PAPER_MODELS", &models)
        .output()
        .unwrap();
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(stdout.lines().count(), 11, "{stdout}");
    assert!(
        !stdout.contains("`nordland`") && !stdout.contains("`calc`"),
        "{stdout}"
    );
    assert!(stdout.contains(&format!(
        "missing: technique `netvlad`: model file {} is missing: ",
        models.join("netvlad.onnx").display()
    )));
}

#[test]
fn shared_experiments_are_ready_once_fetched() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let data = data.to_str().unwrap();
    let mirror = shared.join("datasets");
    let bench = shared.join("vpr-bench");
    // `default` needs the open_nsfw model: VPR_OPENNSFW_MODEL (from `cargo xtask setup`'s
    // env.sh) names it, else it would be in this empty cache.
    let cache = tmp.path().join("cache");
    let out = vpr(
        &[
            "--data-root",
            data,
            "--quiet",
            "data",
            "fetch",
            "--experiment",
            "default",
            "--mirror",
            mirror.to_str().unwrap(),
        ],
        tmp.path(),
        &cache,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Before the fetch nothing is there: the missing datasets are listed.
    let empty = tmp.path().join("empty");
    let out = vpr(
        &[
            "--data-root",
            empty.to_str().unwrap(),
            "experiment",
            "check",
            "--experiment",
            "vpr-bench-spedtest",
            "--vpr-bench-dir",
            bench.to_str().unwrap(),
        ],
        tmp.path(),
        &cache,
    );
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(
        String::from_utf8(out.stdout).unwrap().trim(),
        format!(
            "missing: dataset `sped-thumbs`: {} is missing: run `vpr data fetch sped-thumbs`",
            empty.join("sped-thumbs").display()
        )
    );
    for experiment in ["vpr-bench-spedtest", "default"] {
        let out = vpr(
            &[
                "--data-root",
                data,
                "experiment",
                "check",
                "--experiment",
                experiment,
                "--vpr-bench-dir",
                bench.to_str().unwrap(),
            ],
            tmp.path(),
            &cache,
        );
        let stdout = String::from_utf8(out.stdout).unwrap();
        let model_present =
            std::env::var_os("VPR_OPENNSFW_MODEL").is_some_and(|m| Path::new(&m).is_file());
        if model_present {
            assert!(out.status.success(), "{experiment}: {stdout}");
            assert_eq!(stdout.trim(), "ready", "{experiment}");
        } else {
            // Without `cargo xtask setup` only the open_nsfw model is missing.
            assert!(
                stdout
                    .lines()
                    .all(|l| l.contains("open-nsfw.onnx is missing: run `cargo xtask setup`")),
                "{experiment}: {stdout}"
            );
        }
    }
}

#[test]
fn a_missing_model_fails_only_its_technique_with_a_clear_message() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let corridor = shared.join("datasets/corridor");
    let out = vpr(
        &[
            "similarity",
            "--technique",
            "netvlad",
            "--dataset",
            corridor.to_str().unwrap(),
            "--out",
            "netvlad.npy",
        ],
        tmp.path(),
        &cache,
    );
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert_eq!(
        stderr.trim(),
        format!(
            "error: technique `netvlad`: model file {} is missing: export NetVLAD (VGG16, Pittsburgh 30k: netvlad_tf's vd16_pitts30k_conv5_3_vlad_preL2_intra_white, whitened PCA to 4096) to ONNX and put it there, or set VPR_PAPER_MODELS (see data-manifests/techniques-paper.toml)",
            cache.join("models/paper/netvlad.onnx").display()
        )
    );
    assert!(!tmp.path().join("netvlad.npy").exists());
    // The same manifests still run a technique that needs no model file.
    let out = vpr(
        &[
            "--artifacts",
            "artifacts",
            "similarity",
            "--technique",
            "sad",
            "--dataset",
            corridor.to_str().unwrap(),
            "--out",
            "sad.npy",
        ],
        tmp.path(),
        &cache,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(tmp.path().join("sad.npy").is_file());
}
