//! Filling the data root: datasets come from a local mirror or, where the manifest names one,
//! a URL; either way they are verified against the manifest's checksum before use.
//!
//! A user-supplied dataset (`source = "user"`) has no URL and usually no checksum: it is
//! copied from the mirror when the mirror happens to hold it, otherwise [`fetch`] fails with
//! [`DataError::NotSupplied`], which names the folder it must be in and where to get it.
//!
//! A fetched dataset is assembled in a temp folder under the data root and renamed into place
//! only when complete and verified, so an interrupted fetch leaves nothing that looks usable.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use crate::atomic::sync_dir;
use crate::dataset::content_checksum;
use crate::manifest::DatasetEntry;
use crate::{DataError, Result};

/// How [`fetch`] obtained a dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FetchOutcome {
    /// It was already under the data root and verified.
    Present,
    /// It was already under the data root; the manifest pins no checksum to verify it by.
    PresentUnpinned,
    /// It was copied from the mirror.
    FromMirror(PathBuf),
    /// It was downloaded from this URL.
    Downloaded(String),
}

/// Verifies that the folder `dir` holds exactly the content `entry` records; returns whether
/// there was a checksum to verify (a user-supplied dataset may have none).
pub fn verify(entry: &DatasetEntry, dir: &Path) -> Result<bool> {
    let Some(expected) = &entry.checksum else {
        return Ok(false);
    };
    let actual = content_checksum(dir)?;
    if actual != *expected {
        return Err(DataError::Checksum {
            dataset: entry.name.clone(),
            path: dir.to_owned(),
            expected: expected.clone(),
            actual,
        });
    }
    Ok(true)
}

/// Makes `entry` present and verified under `data_root`.
///
/// An existing folder is verified and never overwritten (a mismatch is an error the user
/// resolves); a missing one is copied from `mirror` if the mirror has it, or downloaded from
/// the manifest's URL (a zip of the dataset folder).
pub fn fetch(
    entry: &DatasetEntry,
    data_root: &Path,
    mirror: Option<&Path>,
) -> Result<FetchOutcome> {
    let dest = data_root.join(&entry.folder);
    if dest.exists() {
        return Ok(if verify(entry, &dest)? {
            FetchOutcome::Present
        } else {
            FetchOutcome::PresentUnpinned
        });
    }
    let in_mirror = mirror.is_some_and(|m| m.join(&entry.folder).is_dir());
    if entry.is_user_supplied() && !in_mirror {
        return Err(DataError::NotSupplied {
            dataset: entry.name.clone(),
            path: dest,
            obtain: entry.how_to_get(),
        });
    }
    fs::create_dir_all(data_root).map_err(|e| DataError::io(data_root, e))?;
    let staging = tempfile::Builder::new()
        .prefix(&format!(".fetch-{}-", entry.folder))
        .tempdir_in(data_root)
        .map_err(|e| DataError::io(data_root, e))?;
    let outcome = match mirror.map(|m| m.join(&entry.folder)).filter(|p| p.is_dir()) {
        Some(source) => {
            copy_tree(&source, &staging.path().join("d"))?;
            FetchOutcome::FromMirror(source)
        }
        None => {
            let Some(url) = &entry.url else {
                return Err(DataError::Fetch {
                    dataset: entry.name.clone(),
                    reason: format!(
                        "not at {}, not in the mirror{} and the manifest names no url",
                        dest.display(),
                        mirror.map_or(" (VPR_DATA_MIRROR is not set)".into(), |m| format!(
                            " {}",
                            m.display()
                        ))
                    ),
                });
            };
            download_zip(entry, url, staging.path())?;
            FetchOutcome::Downloaded(url.clone())
        }
    };
    let assembled = staging.path().join("d");
    verify(entry, &assembled)?;
    fs::rename(&assembled, &dest).map_err(|e| DataError::io(&dest, e))?;
    sync_dir(data_root);
    Ok(outcome)
}

/// Copies a folder tree (files and folders; links are followed).
fn copy_tree(from: &Path, to: &Path) -> Result<()> {
    for entry in walkdir::WalkDir::new(from).follow_links(true) {
        let entry =
            entry.map_err(|e| DataError::io(e.path().unwrap_or(from).to_owned(), e.into()))?;
        let rel = entry.path().strip_prefix(from).unwrap_or(entry.path());
        let target = to.join(rel);
        if entry.file_type().is_dir() {
            fs::create_dir_all(&target).map_err(|e| DataError::io(&target, e))?;
        } else {
            fs::copy(entry.path(), &target).map_err(|e| DataError::io(entry.path(), e))?;
        }
    }
    Ok(())
}

/// Downloads a zip from `url` into `staging`, extracts it, and leaves the dataset at
/// `staging/d` (the archive may hold the dataset's files or one folder around them).
fn download_zip(entry: &DatasetEntry, url: &str, staging: &Path) -> Result<()> {
    let fail = |reason: String| DataError::Fetch {
        dataset: entry.name.clone(),
        reason,
    };
    let archive = staging.join("download.zip");
    let response = ureq::get(url)
        .call()
        .map_err(|e| fail(format!("download of {url} failed: {e}")))?;
    let mut file = fs::File::create(&archive).map_err(|e| DataError::io(&archive, e))?;
    io::copy(&mut response.into_body().into_reader(), &mut file)
        .map_err(|e| fail(format!("download of {url} broke off: {e}")))?;
    file.sync_all().map_err(|e| DataError::io(&archive, e))?;
    let file = fs::File::open(&archive).map_err(|e| DataError::io(&archive, e))?;
    let mut zip =
        zip::ZipArchive::new(file).map_err(|e| fail(format!("{url} is not a zip archive: {e}")))?;
    let extracted = staging.join("x");
    zip.extract(&extracted)
        .map_err(|e| fail(format!("cannot extract {url}: {e}")))?;
    // An archive of the folder itself holds one folder; an archive of its content holds query/.
    let mut children: Vec<PathBuf> = fs::read_dir(&extracted)
        .map_err(|e| DataError::io(&extracted, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    let root = match children.as_mut_slice() {
        [only] if only.is_dir() && !extracted.join("query").exists() => only.clone(),
        _ => extracted,
    };
    let dest = staging.join("d");
    fs::rename(&root, &dest).map_err(|e| DataError::io(&dest, e))
}
