//! Unpacking `.tar.gz` archives built inside each test (and one real upstream archive): only
//! kept entries are written, hostile or damaged archives leave nothing behind.

use std::fs;
use std::io::Write;
use std::path::Path;

use flate2::Compression;
use flate2::write::GzEncoder;
use vpr_project::archive::{UnpackReport, unpack_tar_gz};

/// A gzip-compressed tar of `files` (path, content) and folders (paths ending in `/`).
fn tar_gz(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut builder = tar::Builder::new(GzEncoder::new(Vec::new(), Compression::default()));
    for (path, data) in entries {
        let mut header = tar::Header::new_gnu();
        if path.ends_with('/') {
            header.set_entry_type(tar::EntryType::Directory);
            header.set_mode(0o755);
            header.set_size(0);
            builder.append_data(&mut header, path, &[][..]).unwrap();
        } else {
            header.set_mode(0o644);
            header.set_size(data.len() as u64);
            builder.append_data(&mut header, path, *data).unwrap();
        }
    }
    builder.into_inner().unwrap().finish().unwrap()
}

/// A gzip-compressed tar whose one entry is written with a raw header, so that paths and types
/// the builder would refuse (`..`, links) can be made.
fn tar_gz_raw(name: &str, kind: tar::EntryType, link: Option<&str>) -> Vec<u8> {
    let mut header = tar::Header::new_gnu();
    header.as_old_mut().name[..name.len()].copy_from_slice(name.as_bytes());
    if let Some(link) = link {
        header.as_old_mut().linkname[..link.len()].copy_from_slice(link.as_bytes());
    }
    header.set_entry_type(kind);
    header.set_mode(0o644);
    header.set_size(0);
    header.set_cksum();
    let mut tar = header.as_bytes().to_vec();
    tar.extend_from_slice(&[0; 1024]);
    let mut gz = GzEncoder::new(Vec::new(), Compression::default());
    gz.write_all(&tar).unwrap();
    gz.finish().unwrap()
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let path = dir.join(name);
    fs::write(&path, bytes).unwrap();
    path
}

/// The names in a folder, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// A file's bytes that do not compress to almost nothing, so an archive of it is long enough
/// to cut in the middle of its data.
fn noise(n: usize) -> Vec<u8> {
    let mut x: u32 = 0x1234_5678;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as u8
        })
        .collect()
}

#[test]
fn unpacks_only_what_the_filter_keeps() {
    let tmp = tempfile::tempdir().unwrap();
    let archive = write(
        tmp.path(),
        "a.tar.gz",
        &tar_gz(&[
            ("repo/", b""),
            ("repo/README.md", b"readme"),
            ("repo/data/", b""),
            ("repo/data/winter/", b""),
            ("repo/data/winter/1.png", b"one"),
            ("repo/data/winter/2.png", b"two!"),
            ("repo/data/summer/1.png", b"sun"),
        ]),
    );
    let dest = tmp.path().join("out");
    let seen = std::cell::RefCell::new(Vec::new());
    let report = unpack_tar_gz(&archive, &dest, &|p| {
        seen.borrow_mut().push(p.to_owned());
        p.starts_with("repo/data/winter/")
    })
    .unwrap();
    assert_eq!(report, UnpackReport { files: 2, bytes: 7 });
    assert_eq!(
        fs::read(dest.join("repo/data/winter/2.png")).unwrap(),
        b"two!"
    );
    assert_eq!(names(&dest.join("repo/data")), ["winter"]);
    assert_eq!(names(&dest.join("repo")), ["data"]);
    assert!(seen.borrow().contains(&"repo/data/winter/".to_owned()));
    assert_eq!(
        names(tmp.path()),
        ["a.tar.gz", "out"],
        "no staging folder left"
    );
}

#[test]
fn truncated_archive_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let big = noise(200_000);
    let whole = tar_gz(&[("x/a.bin", &big), ("x/b.bin", b"after")]);
    let archive = write(tmp.path(), "cut.tar.gz", &whole[..whole.len() / 2]);
    let dest = tmp.path().join("out");
    let err = unpack_tar_gz(&archive, &dest, &|_| true)
        .unwrap_err()
        .to_string();
    assert!(err.contains(&archive.display().to_string()), "{err}");
    assert!(err.contains("is truncated or corrupt"), "{err}");
    assert_eq!(
        names(tmp.path()),
        ["cut.tar.gz"],
        "no dest and no staging folder"
    );
}

#[test]
fn archive_cut_after_its_last_entry_is_still_caught() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = tar_gz(&[("x/a.txt", b"hello")]);
    // Drops the gzip trailer (CRC and length) only: every tar block is still there.
    let archive = write(tmp.path(), "cut.tar.gz", &whole[..whole.len() - 4]);
    let err = unpack_tar_gz(&archive, &tmp.path().join("out"), &|_| true)
        .unwrap_err()
        .to_string();
    assert!(err.contains("is truncated or corrupt"), "{err}");
    assert_eq!(names(tmp.path()), ["cut.tar.gz"]);
}

#[test]
fn corrupt_archive_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let archive = write(tmp.path(), "junk.tar.gz", b"this is not gzip at all");
    let err = unpack_tar_gz(&archive, &tmp.path().join("out"), &|_| true)
        .unwrap_err()
        .to_string();
    assert!(err.contains("junk.tar.gz is truncated or corrupt"), "{err}");
    assert_eq!(names(tmp.path()), ["junk.tar.gz"]);
}

#[test]
fn entry_climbing_out_is_refused_even_when_not_kept() {
    let tmp = tempfile::tempdir().unwrap();
    let archive = write(
        tmp.path(),
        "evil.tar.gz",
        &tar_gz_raw("../evil", tar::EntryType::Regular, None),
    );
    let dest = tmp.path().join("sub").join("out");
    let err = unpack_tar_gz(&archive, &dest, &|_| false)
        .unwrap_err()
        .to_string();
    assert!(err.contains("evil.tar.gz"), "{err}");
    assert!(err.contains("`../evil`"), "{err}");
    assert!(err.contains("refused"), "{err}");
    assert!(names(&tmp.path().join("sub")).is_empty());
    assert!(!tmp.path().join("evil").exists());
}

#[test]
fn absolute_entry_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let archive = write(
        tmp.path(),
        "abs.tar.gz",
        &tar_gz_raw("/tmp/evil", tar::EntryType::Regular, None),
    );
    let err = unpack_tar_gz(&archive, &tmp.path().join("out"), &|_| true)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`/tmp/evil`"), "{err}");
    assert_eq!(names(tmp.path()), ["abs.tar.gz"]);
}

#[test]
fn symlink_entry_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let archive = write(
        tmp.path(),
        "link.tar.gz",
        &tar_gz_raw("x/link", tar::EntryType::Symlink, Some("/etc/passwd")),
    );
    let err = unpack_tar_gz(&archive, &tmp.path().join("out"), &|_| true)
        .unwrap_err()
        .to_string();
    assert!(err.contains("link.tar.gz"), "{err}");
    assert!(err.contains("`x/link`, which is a link"), "{err}");
    assert_eq!(names(tmp.path()), ["link.tar.gz"]);
}

#[test]
fn existing_destination_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let archive = write(tmp.path(), "a.tar.gz", &tar_gz(&[("a.txt", b"a")]));
    let dest = tmp.path().join("out");
    fs::create_dir(&dest).unwrap();
    fs::write(dest.join("mine.txt"), b"keep").unwrap();
    let err = unpack_tar_gz(&archive, &dest, &|_| true)
        .unwrap_err()
        .to_string();
    assert!(err.contains("already exists"), "{err}");
    assert_eq!(names(&dest), ["mine.txt"]);
    assert_eq!(names(tmp.path()), ["a.tar.gz", "out"]);
}

#[test]
fn real_seqslam_archive_winter_folder() {
    let Some(shared) = vpr_data::testing::shared_dir() else {
        return;
    };
    let prefix = "seqslam-38311ace3bec3f4acec10c684fd81e28d02143fd";
    let archive = shared.join(format!("upstream/{prefix}.tar.gz"));
    let winter = format!("{prefix}/datasets/nordland_trimmed/winter/");
    let tmp = tempfile::tempdir().unwrap();
    let dest = tmp.path().join("seqslam");
    let report = unpack_tar_gz(&archive, &dest, &|p| p.starts_with(&winter)).unwrap();
    // `tar tzf` lists 3,576 files under winter/ (8,428,048 bytes).
    assert_eq!(
        report,
        UnpackReport {
            files: 3576,
            bytes: 8_428_048
        }
    );
    assert_eq!(fs::read_dir(dest.join(&winter)).unwrap().count(), 3576);
    assert_eq!(
        names(&dest.join(format!("{prefix}/datasets/nordland_trimmed"))),
        ["winter"]
    );
    assert_eq!(names(tmp.path()), ["seqslam"]);
}
