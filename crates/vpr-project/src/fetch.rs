//! Filling the data root: datasets come from a local mirror, are derived from their public
//! sources by their manifest recipe, or are downloaded from a URL; whichever way, they are
//! verified against the manifest's content checksum before use.
//!
//! The order is: present and verified under the data root, else the mirror (`VPR_DATA_MIRROR`),
//! else the recipe (the public sources, downloaded into the cache by [`Upstream`]), else the
//! entry's `url`. [`From`] narrows that to one way.
//!
//! A user-supplied dataset (`source = "user"`) has no recipe and no URL: it is copied from the
//! mirror when the mirror happens to hold it, otherwise [`fetch`] fails with
//! [`ProjectError::NotSupplied`], which names the folder it must be in and where to get it.
//!
//! A fetched dataset is assembled in a temp folder under the data root and renamed into place
//! only when complete and verified, so an interrupted fetch leaves nothing that looks usable.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use crate::derive::Recipe;
use crate::download::Progress;
use crate::manifest::{DatasetEntry, Manifests};
use crate::upstream::Upstream;
use crate::{ProjectError, Result};
use vpr_data::atomic::sync_dir;
use vpr_data::dataset::content_checksum;

/// How [`fetch`] obtained a dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FetchOutcome {
    /// It was already under the data root and verified.
    Present,
    /// It was already under the data root; the manifest pins no checksum to verify it by.
    PresentUnpinned,
    /// It was copied from the mirror.
    FromMirror(PathBuf),
    /// It was derived by its recipe from these public sources (their names).
    Derived(Vec<String>),
    /// It was downloaded from this URL.
    Downloaded(String),
}

/// Which way a missing dataset may come.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum From {
    /// The mirror, else the recipe, else the URL.
    #[default]
    Any,
    /// The mirror only.
    Mirror,
    /// The recipe only (the public sources), even when the mirror has the dataset.
    Upstream,
}

/// Where [`fetch`] may look, and whom it tells of download progress.
pub struct FetchPlan<'a> {
    /// The manifests (for the sources recipes name).
    pub manifests: &'a Manifests,
    /// A folder of datasets in VPR-Bench's layout.
    pub mirror: Option<&'a Path>,
    /// Where public sources are downloaded and unpacked; without it recipes are not applied.
    pub upstream: Option<&'a Upstream>,
    /// Which ways are allowed.
    pub from: From,
    /// Called with the archive's file name as each download makes progress.
    pub progress: &'a (dyn Fn(&str, Progress) + Sync),
}

/// Verifies that the folder `dir` holds exactly the content `entry` records; returns whether
/// there was a checksum to verify (a user-supplied dataset may have none).
pub fn verify(entry: &DatasetEntry, dir: &Path) -> Result<bool> {
    if entry.checksum.is_none() {
        return Ok(false);
    }
    check_checksum(entry, dir, content_checksum(dir)?)?;
    Ok(true)
}

/// Checks that `actual`, the content checksum of the folder `dir`, is the one `entry` records
/// (if it records one).
pub fn check_checksum(entry: &DatasetEntry, dir: &Path, actual: String) -> Result<()> {
    match &entry.checksum {
        Some(expected) if *expected != actual => Err(ProjectError::Checksum {
            dataset: entry.name.clone(),
            path: dir.to_owned(),
            expected: expected.clone(),
            actual,
        }),
        _ => Ok(()),
    }
}

/// Makes `entry` present and verified under `data_root`.
///
/// An existing folder is verified and never overwritten (a mismatch is an error the user
/// resolves); a missing one is copied from the mirror if it has it, derived by the entry's
/// recipe from the public sources, or downloaded from the manifest's URL (a zip of the dataset
/// folder), as `plan.from` allows.
pub fn fetch(entry: &DatasetEntry, data_root: &Path, plan: &FetchPlan<'_>) -> Result<FetchOutcome> {
    let dest = data_root.join(&entry.folder);
    if dest.exists() {
        return Ok(if verify(entry, &dest)? {
            FetchOutcome::Present
        } else {
            FetchOutcome::PresentUnpinned
        });
    }
    let in_mirror = plan
        .mirror
        .map(|m| m.join(&entry.folder))
        .filter(|p| p.is_dir() && plan.from != From::Upstream);
    if entry.is_user_supplied() && in_mirror.is_none() {
        return Err(ProjectError::NotSupplied {
            dataset: entry.name.clone(),
            path: dest,
            obtain: entry.how_to_get(),
        });
    }
    let recipe = entry.recipe.as_ref().filter(|_| plan.from != From::Mirror);
    let url = entry.url.as_ref().filter(|_| plan.from == From::Any);
    let way = in_mirror
        .map(Way::Mirror)
        .or(recipe.map(Way::Recipe))
        .or(url.map(Way::Url))
        .ok_or_else(|| nowhere(entry, &dest, plan))?;
    fs::create_dir_all(data_root).map_err(|e| ProjectError::io(data_root, e))?;
    let staging = tempfile::Builder::new()
        .prefix(&format!(".fetch-{}-", entry.folder))
        .tempdir_in(data_root)
        .map_err(|e| ProjectError::io(data_root, e))?;
    let assembled = staging.path().join("d");
    let outcome = match way {
        Way::Mirror(source) => {
            copy_tree(&source, &assembled)?;
            FetchOutcome::FromMirror(source)
        }
        Way::Recipe(recipe) => derive(entry, recipe, plan, &assembled)?,
        Way::Url(url) => {
            download_zip(entry, url, staging.path())?;
            FetchOutcome::Downloaded(url.clone())
        }
    };
    verify(entry, &assembled)?;
    fs::rename(&assembled, &dest).map_err(|e| ProjectError::io(&dest, e))?;
    sync_dir(data_root);
    Ok(outcome)
}

/// The way a missing dataset comes.
enum Way<'a> {
    Mirror(PathBuf),
    Recipe(&'a Recipe),
    Url(&'a String),
}

/// Applies `entry`'s recipe into `out`, unpacking the sources it reads first.
fn derive(
    entry: &DatasetEntry,
    recipe: &Recipe,
    plan: &FetchPlan<'_>,
    out: &Path,
) -> Result<FetchOutcome> {
    let Some(upstream) = plan.upstream else {
        return Err(ProjectError::Fetch {
            dataset: entry.name.clone(),
            reason:
                "its recipe needs the public sources, but no cache folder is set (set VPR_CACHE)"
                    .into(),
        });
    };
    let root = |name: &str| -> Result<PathBuf> {
        let source = plan.manifests.source(name)?;
        let file = source.archive_name();
        upstream.ensure(source, &|p| (plan.progress)(&file, p))
    };
    recipe.apply(&entry.name, &root, out)?;
    Ok(FetchOutcome::Derived(
        recipe.sources().into_iter().map(str::to_owned).collect(),
    ))
}

/// The error for a dataset that no allowed way can supply.
fn nowhere(entry: &DatasetEntry, dest: &Path, plan: &FetchPlan<'_>) -> ProjectError {
    let mirror = match plan.mirror {
        Some(m) => format!("not in the mirror {}", m.display()),
        None => "not in the mirror (VPR_DATA_MIRROR is not set)".into(),
    };
    let reason = match plan.from {
        From::Mirror => format!("not at {} and {mirror}", dest.display()),
        From::Upstream => format!(
            "not at {} and the manifest gives no recipe to derive it from public sources",
            dest.display()
        ),
        From::Any => format!(
            "not at {}, {mirror} and the manifest names no recipe or url",
            dest.display()
        ),
    };
    ProjectError::Fetch {
        dataset: entry.name.clone(),
        reason,
    }
}

/// Copies a folder tree (files and folders; links are followed).
fn copy_tree(from: &Path, to: &Path) -> Result<()> {
    for entry in walkdir::WalkDir::new(from).follow_links(true) {
        let entry =
            entry.map_err(|e| ProjectError::io(e.path().unwrap_or(from).to_owned(), e.into()))?;
        let rel = entry.path().strip_prefix(from).unwrap_or(entry.path());
        let target = to.join(rel);
        if entry.file_type().is_dir() {
            fs::create_dir_all(&target).map_err(|e| ProjectError::io(&target, e))?;
        } else {
            fs::copy(entry.path(), &target).map_err(|e| ProjectError::io(entry.path(), e))?;
        }
    }
    Ok(())
}

/// Downloads a zip from `url` into `staging`, extracts it, and leaves the dataset at
/// `staging/d` (the archive may hold the dataset's files or one folder around them).
fn download_zip(entry: &DatasetEntry, url: &str, staging: &Path) -> Result<()> {
    let fail = |reason: String| ProjectError::Fetch {
        dataset: entry.name.clone(),
        reason,
    };
    let archive = staging.join("download.zip");
    let response = ureq::get(url)
        .call()
        .map_err(|e| fail(format!("download of {url} failed: {e}")))?;
    let mut file = fs::File::create(&archive).map_err(|e| ProjectError::io(&archive, e))?;
    io::copy(&mut response.into_body().into_reader(), &mut file)
        .map_err(|e| fail(format!("download of {url} broke off: {e}")))?;
    file.sync_all().map_err(|e| ProjectError::io(&archive, e))?;
    let file = fs::File::open(&archive).map_err(|e| ProjectError::io(&archive, e))?;
    let mut zip =
        zip::ZipArchive::new(file).map_err(|e| fail(format!("{url} is not a zip archive: {e}")))?;
    let extracted = staging.join("x");
    zip.extract(&extracted)
        .map_err(|e| fail(format!("cannot extract {url}: {e}")))?;
    // An archive of the folder itself holds one folder; an archive of its content holds query/.
    let mut children: Vec<PathBuf> = fs::read_dir(&extracted)
        .map_err(|e| ProjectError::io(&extracted, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    let root = match children.as_mut_slice() {
        [only] if only.is_dir() && !extracted.join("query").exists() => only.clone(),
        _ => extracted,
    };
    let dest = staging.join("d");
    fs::rename(&root, &dest).map_err(|e| ProjectError::io(&dest, e))
}
