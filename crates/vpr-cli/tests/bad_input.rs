//! Bad input through the real `vpr` binary: each case exits non-zero with one clear line that
//! names the file and the problem, never a panic, and leaves no output file behind.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use vpr_data::testing::shared_dir;

fn vpr(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vpr"))
        .args(args)
        .current_dir(cwd)
        .env_remove("VPR_DATA_ROOT")
        .env_remove("VPR_DATA_MIRROR")
        .output()
        .expect("vpr runs")
}

/// Runs `vpr` expecting failure; returns stderr after checking it has no panic.
fn fails(args: &[&str], cwd: &Path) -> String {
    let out = vpr(args, cwd);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "vpr {args:?} succeeded: {stderr}");
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

fn png(path: &Path, value: u8) {
    image::GrayImage::from_pixel(8, 6, image::Luma([value]))
        .save(path)
        .unwrap();
}

/// A valid 3×3 dataset with the project's CSV ground truth.
fn tiny_dataset(root: &Path) -> PathBuf {
    let dir = root.join("tiny");
    for sub in ["query", "ref"] {
        fs::create_dir_all(dir.join(sub)).unwrap();
        for i in 0..3 {
            png(&dir.join(sub).join(format!("{i:07}.png")), 40 * i as u8);
        }
    }
    fs::write(
        dir.join("ground_truth.csv"),
        "query,refs\n0,0\n1,1\n2,2 1\n",
    )
    .unwrap();
    dir
}

fn write_npy_f32(path: &Path, rows: usize, cols: usize, values: &[f32]) {
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in values {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    fs::write(path, bytes).unwrap();
}

#[test]
fn tiny_dataset_is_valid() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tiny_dataset(tmp.path());
    let out = vpr(&["data", "check", ds.to_str().unwrap()], tmp.path());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        stdout.trim(),
        "tiny: 3 queries, 3 references, images 8x6, ground truth ok (0 without a true match)"
    );
    let s = tmp.path().join("s.npy");
    write_npy_f32(&s, 3, 3, &[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.5]);
    let out = vpr(
        &[
            "recall",
            "--dataset",
            "tiny",
            "--similarity",
            "s.npy",
            "--json",
        ],
        tmp.path(),
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        // Every top-1 score is 1, one threshold: precision 2/3 at recall 1, so AUC-PR is
        // (2/3 + 1) / 2, no recall at full precision and extended precision (2/3 + 0) / 2.
        r#"{"recall@1":0.6666666666666666,"recall@5":1.0,"recall@10":1.0,"pr_auc":0.8333333333333333,"recall@100p":0.0,"extended_precision":0.3333333333333333,"queries":3,"queries_with_match":3,"soft_only":0}"#
    );
}

#[test]
fn missing_and_empty_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tiny_dataset(tmp.path());
    let err = fails(&["data", "check", "nowhere"], tmp.path());
    assert!(
        err.contains("`nowhere` is neither a file, a folder nor a dataset"),
        "{err}"
    );
    fs::remove_dir_all(ds.join("ref")).unwrap();
    let err = fails(&["data", "check", "tiny"], tmp.path());
    assert!(err.contains("tiny: missing folder `ref`"), "{err}");
    fs::create_dir(ds.join("ref")).unwrap();
    let err = fails(&["data", "check", "tiny"], tmp.path());
    assert!(err.contains("tiny/ref: folder holds no image"), "{err}");
}

#[test]
fn non_image_and_corrupt_image() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tiny_dataset(tmp.path());
    fs::write(ds.join("query/notes.txt"), "hello").unwrap();
    let err = fails(&["data", "check", "tiny"], tmp.path());
    assert!(
        err.contains("tiny/query/notes.txt: not an image file"),
        "{err}"
    );
    fs::remove_file(ds.join("query/notes.txt")).unwrap();
    fs::write(ds.join("ref/0000001.png"), b"\x89PNG\r\n\x1a\n garbage").unwrap();
    let err = fails(&["data", "check", "tiny"], tmp.path());
    assert!(
        err.contains("tiny/ref/0000001.png: cannot decode image"),
        "{err}"
    );
}

#[test]
fn ground_truth_out_of_range_or_wrong_length() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tiny_dataset(tmp.path());
    fs::write(ds.join("ground_truth.csv"), "query,refs\n0,0\n1,7\n2,2\n").unwrap();
    let err = fails(&["data", "check", "tiny"], tmp.path());
    assert!(
        err.contains(
            "ground_truth.csv: query 1 lists reference 7, but the dataset has 3 references"
        ),
        "{err}"
    );
    fs::write(ds.join("ground_truth.csv"), "query,refs\n0,0\n1,1\n").unwrap();
    let err = fails(&["data", "check", "tiny"], tmp.path());
    assert!(
        err.contains("ground truth has 2 rows but the dataset has 3 queries"),
        "{err}"
    );
}

#[test]
fn truncated_non_npy_and_misfitting_matrices() {
    let tmp = tempfile::tempdir().unwrap();
    tiny_dataset(tmp.path());
    let s = tmp.path().join("s.npy");
    write_npy_f32(&s, 3, 3, &[0.5; 9]);
    let bytes = fs::read(&s).unwrap();
    fs::write(&s, &bytes[..bytes.len() - 5]).unwrap();
    let recall = ["recall", "--dataset", "tiny", "--similarity", "s.npy"];
    let err = fails(&recall, tmp.path());
    assert!(
        err.contains("s.npy: not a valid .npy file: header claims 36 data bytes"),
        "{err}"
    );
    assert!(err.contains("(truncated)"), "{err}");
    fs::write(&s, "a,b\n1,2\n").unwrap();
    let err = fails(&recall, tmp.path());
    assert!(err.contains("s.npy: not a valid .npy file"), "{err}");
    write_npy_f32(&s, 2, 3, &[0.5; 6]);
    let err = fails(&recall, tmp.path());
    assert!(
        err.contains(
            "s.npy: similarity matrix is 2x3 but the dataset has 3 queries and 3 references"
        ),
        "{err}"
    );
    write_npy_f32(
        &s,
        3,
        3,
        &[0.5, 0.1, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let err = fails(&recall, tmp.path());
    assert!(
        err.contains("s.npy: non-finite value at row 0, column 2"),
        "{err}"
    );
}

#[test]
fn pickles_that_are_not_the_expected_object_array() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let ds = tiny_dataset(tmp.path());
    // A precomputed-matches file where ground truth belongs, and the reverse.
    let pre =
        shared.join("vpr-bench/precomputed_matches/SPEDTEST/HOG/precomputed_data_corrected.npy");
    let gt = shared.join("vpr-bench/ground-truth/corridor/ground_truth_new.npy");
    let err = fails(&["data", "check", pre.to_str().unwrap()], tmp.path());
    assert!(
        err.contains("expected an object array of shape (N, 2), found shape [6]"),
        "{err}"
    );
    let out = tmp.path().join("out.npy");
    let err = fails(
        &[
            "import",
            "vpr-bench",
            gt.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(
        err.contains("expected VPR-Bench precomputed matches (an object array of 6 items), found an object array of 222 items"),
        "{err}"
    );
    assert!(!out.exists(), "no output after a failed import");
    // A matrix that does not fit the dataset it is imported for.
    let err = fails(
        &[
            "import",
            "vpr-bench",
            pre.to_str().unwrap(),
            "--out",
            "o.npy",
            "--dataset",
            "tiny",
        ],
        tmp.path(),
    );
    assert!(
        err.contains("similarity matrix is 607x607 but the dataset has 3 queries"),
        "{err}"
    );
    assert!(!tmp.path().join("o.npy").exists());
    // A numeric array where the pickled object array belongs.
    fs::remove_file(ds.join("ground_truth.csv")).unwrap();
    write_npy_f32(&ds.join("ground_truth_new.npy"), 3, 2, &[0.0; 6]);
    let err = fails(&["data", "check", "tiny"], tmp.path());
    assert!(
        err.contains("ground_truth_new.npy: expected a pickled object array"),
        "{err}"
    );
}

#[test]
fn tampered_dataset_fails_its_checksum() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let mirror = shared.join("datasets");
    let out = vpr(
        &[
            "--data-root",
            data.to_str().unwrap(),
            "data",
            "fetch",
            "corridor",
            "--mirror",
            mirror.to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Another valid image in its place: decodes, but not to the pinned content.
    fs::copy(
        data.join("corridor/query/0000006.jpg"),
        data.join("corridor/query/0000005.jpg"),
    )
    .unwrap();
    let err = fails(
        &[
            "--data-root",
            data.to_str().unwrap(),
            "data",
            "check",
            "corridor",
        ],
        tmp.path(),
    );
    assert!(err.contains("dataset `corridor` at"), "{err}");
    assert!(
        err.contains("does not match the manifest's b0fe2fb160a93552"),
        "{err}"
    );
    // Bytes that are no image at all: the file is named.
    fs::write(data.join("corridor/query/0000005.jpg"), b"tampered").unwrap();
    let args = [
        "--data-root",
        data.to_str().unwrap(),
        "data",
        "check",
        "corridor",
    ];
    let err = fails(&args, tmp.path());
    assert!(
        err.contains("corridor/query/0000005.jpg: cannot decode image"),
        "{err}"
    );
    // A truncated JPEG is refused as libjpeg-turbo reports it, never filled in with grey.
    let whole = fs::read(mirror.join("corridor/query/0000005.jpg")).unwrap();
    fs::write(
        data.join("corridor/query/0000005.jpg"),
        &whole[..whole.len() / 2],
    )
    .unwrap();
    let err = fails(&args, tmp.path());
    assert!(
        err.contains("corridor/query/0000005.jpg: cannot decode jpeg"),
        "{err}"
    );
}

#[test]
fn fusing_misfitting_matrices_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    write_npy_f32(&tmp.path().join("a.npy"), 2, 2, &[0.0, 1.0, 1.0, 0.0]);
    write_npy_f32(&tmp.path().join("b.npy"), 2, 3, &[0.0; 6]);
    write_npy_f32(
        &tmp.path().join("c.npy"),
        2,
        2,
        &[0.0, f32::INFINITY, 1.0, 0.0],
    );
    let fuse = |b: &str| {
        fails(
            &[
                "fuse",
                "--similarity",
                "a.npy",
                "--similarity",
                b,
                "--out",
                "f.npy",
            ],
            tmp.path(),
        )
    };
    let err = fuse("b.npy");
    assert!(err.contains("b.npy: 2x3 matrix, but a.npy is 2x2"), "{err}");
    let err = fuse("c.npy");
    assert!(
        err.contains("c.npy: non-finite value at row 0, column 1"),
        "{err}"
    );
    let err = fails(
        &["fuse", "--similarity", "a.npy", "--out", "f.npy"],
        tmp.path(),
    );
    assert!(
        err.contains("fusion needs at least two --similarity matrices"),
        "{err}"
    );
    assert!(!tmp.path().join("f.npy").exists());
}

/// `--out` never replaces what it names when that is not a regular file (as root, `--out
/// /dev/null` once replaced the system's /dev/null with a file); through a symbolic link it
/// writes the file the link points to and keeps the link.
#[cfg(unix)]
#[test]
fn outputs_never_replace_devices_fifos_or_links() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let pre =
        shared.join("vpr-bench/precomputed_matches/SPEDTEST/HOG/precomputed_data_corrected.npy");
    let import = |out: &Path| {
        vpr(
            &[
                "import",
                "vpr-bench",
                pre.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            tmp.path(),
        )
    };
    let fifo = tmp.path().join("fifo.npy");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let err = String::from_utf8_lossy(&import(&fifo).stderr).into_owned();
    assert!(
        err.contains(&format!(
            "{}: is a fifo, not a regular file: refusing to replace it",
            fifo.display()
        )),
        "{err}"
    );
    use std::os::unix::fs::FileTypeExt;
    assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
    let err = String::from_utf8_lossy(&import(Path::new("/dev/null")).stderr).into_owned();
    assert!(
        err.contains("/dev/null: is a character device, not a regular file"),
        "{err}"
    );
    assert!(
        fs::symlink_metadata("/dev/null")
            .unwrap()
            .file_type()
            .is_char_device()
    );

    let real = tmp.path().join("real.npy");
    let link = tmp.path().join("link.npy");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let out = import(&link);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert_eq!(
        vpr_data::npy::read_matrix_f32(&real).unwrap().dim(),
        (607, 607)
    );
}

/// `localize --top 0` is refused like `fuse --top-k 0`, before anything runs.
#[test]
fn zero_references_per_query_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let out = vpr(
        &["localize", "--db", "nowhere", "--top", "0", "q.png"],
        tmp.path(),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("invalid value '0' for '--top <TOP>'"), "{err}");
}
