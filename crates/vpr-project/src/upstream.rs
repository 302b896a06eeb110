//! Public sources: the archives the default datasets are derived from, downloaded into the
//! cache and unpacked there once.
//!
//! A `[[source]]` table of `datasets.toml` names a GitHub repository at a pinned commit; its
//! archive `<repo>-<commit>.tar.gz` (GitHub's `archive/<commit>.tar.gz`, whose entries all lie
//! below `<repo>-<commit>/`) is downloaded into `CACHE/downloads/` and the paths the recipes use
//! are unpacked into `CACHE/upstream/<repo>-<commit>/`. GitHub's archives are not byte-stable
//! (they are made afresh from the commit), so an archive is not pinned by its sha256: what is
//! derived from it is verified instead, by each dataset's content checksum.
//!
//! `VPR_UPSTREAM_MIRROR` (a folder, or a base URL) may serve the archives by file name, for
//! machines without access to GitHub and for tests.

use std::fs;
use std::path::PathBuf;

use globset::{Glob, GlobSet, GlobSetBuilder};
use serde::{Deserialize, Serialize};

use crate::archive::unpack_tar_gz;
use crate::download::{DownloadOptions, Progress, download, fetch_file};
use crate::{ProjectError, Result};
use vpr_data::atomic::{sync_dir, write_atomic};

/// One public archive, as a `[[source]]` table of `datasets.toml`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceEntry {
    /// The name recipes refer to it by.
    pub name: String,
    /// `owner/repo` on GitHub.
    pub repository: String,
    /// The pinned commit (40 hex digits).
    pub commit: String,
    /// Where the archive is downloaded from.
    pub url: String,
    /// Its licence.
    pub licence: String,
    /// The paths unpacked from the archive, relative to its `<repo>-<commit>/` folder, as globs
    /// (`*` within a path segment, `**` across segments); everything else is passed over.
    pub paths: Vec<String>,
}

impl SourceEntry {
    /// The repository's name without its owner.
    pub fn repo(&self) -> &str {
        self.repository
            .rsplit_once('/')
            .map_or(self.repository.as_str(), |(_, r)| r)
    }

    /// The folder every entry of the archive lies in: `<repo>-<commit>`.
    pub fn prefix(&self) -> String {
        format!("{}-{}", self.repo(), self.commit)
    }

    /// The archive's file name (also its name in a mirror): `<repo>-<commit>.tar.gz`.
    pub fn archive_name(&self) -> String {
        format!("{}.tar.gz", self.prefix())
    }

    /// Checks the entry's own consistency; `Err` holds the reason.
    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        let name = &self.name;
        if !(self.commit.len() == 40 && self.commit.bytes().all(|b| b.is_ascii_hexdigit())) {
            return Err(format!("source `{name}`: commit is not 40 hex digits"));
        }
        if !self.repository.contains('/') {
            return Err(format!("source `{name}`: repository is not `owner/repo`"));
        }
        if !(self.url.starts_with("https://") || self.url.starts_with("http://")) {
            return Err(format!("source `{name}`: url is not http(s)"));
        }
        if self.paths.is_empty() {
            return Err(format!("source `{name}`: no paths to unpack"));
        }
        self.globs().map(|_| ())
    }

    /// The compiled `paths`.
    fn globs(&self) -> std::result::Result<GlobSet, String> {
        let mut set = GlobSetBuilder::new();
        for p in &self.paths {
            let glob =
                Glob::new(p).map_err(|e| format!("source `{}`: path `{p}`: {e}", self.name))?;
            set.add(glob);
        }
        set.build()
            .map_err(|e| format!("source `{}`: {e}", self.name))
    }
}

/// Where archives come from and where they go.
#[derive(Debug, Clone)]
pub struct Upstream {
    /// The toolkit's cache folder: archives go to `downloads/`, unpacked sources to `upstream/`.
    pub cache: PathBuf,
    /// A folder or base URL serving the archives by file name, used instead of each source's url.
    pub mirror: Option<String>,
    /// Timeouts and retries of downloads.
    pub options: DownloadOptions,
}

/// The marker written into an unpacked source, recording what was unpacked, so that a change
/// of the manifest's paths unpacks again.
const MARKER: &str = ".vpr-unpacked.json";

#[derive(Debug, PartialEq, Eq, Serialize, Deserialize)]
struct Marker {
    archive: String,
    paths: Vec<String>,
}

impl Upstream {
    /// Where `source` is (or will be) unpacked: `CACHE/upstream/<repo>-<commit>`.
    pub fn unpacked_dir(&self, source: &SourceEntry) -> PathBuf {
        self.cache.join("upstream").join(source.prefix())
    }

    /// Where `source`'s archive is (or will be) downloaded: `CACHE/downloads/<file name>`.
    pub fn archive_path(&self, source: &SourceEntry) -> PathBuf {
        self.cache.join("downloads").join(source.archive_name())
    }

    /// Whether `source` is unpacked with the manifest's current paths.
    pub fn is_unpacked(&self, source: &SourceEntry) -> bool {
        let marker = self.unpacked_dir(source).join(MARKER);
        fs::read(&marker)
            .ok()
            .and_then(|b| serde_json::from_slice::<Marker>(&b).ok())
            .is_some_and(|m| m == marker_of(source))
    }

    /// Makes `source` unpacked in the cache and returns its folder (the archive's
    /// `<repo>-<commit>/`): downloads the archive unless it is in `downloads/` already, then
    /// unpacks the manifest's paths into a staging folder renamed into place when whole.
    ///
    /// An archive that cannot be unpacked (truncated, corrupt) is removed from the cache, so the
    /// next run downloads it again instead of failing on it forever.
    pub fn ensure(
        &self,
        source: &SourceEntry,
        progress: &(dyn Fn(Progress) + Sync),
    ) -> Result<PathBuf> {
        let dir = self.unpacked_dir(source);
        if self.is_unpacked(source) {
            return Ok(dir);
        }
        let archive = self.archive_path(source);
        if !archive.is_file() {
            let downloads = self.cache.join("downloads");
            fs::create_dir_all(&downloads).map_err(|e| ProjectError::io(&downloads, e))?;
            match &self.mirror {
                Some(mirror) => {
                    fetch_file(
                        mirror,
                        &source.archive_name(),
                        &downloads,
                        &self.options,
                        progress,
                    )?;
                }
                None => {
                    download(&source.url, &archive, &self.options, progress)?;
                }
            }
        }
        let globs = source.globs().map_err(|reason| ProjectError::Archive {
            path: archive.clone(),
            reason,
        })?;
        let prefix = format!("{}/", source.prefix());
        let keep = |entry: &str| {
            entry
                .strip_prefix(&prefix)
                .is_some_and(|rel| globs.is_match(rel.trim_end_matches('/')))
        };
        let parent = self.cache.join("upstream");
        fs::create_dir_all(&parent).map_err(|e| ProjectError::io(&parent, e))?;
        let staging = tempfile::Builder::new()
            .prefix(".unpack-")
            .tempdir_in(&parent)
            .map_err(|e| ProjectError::io(&parent, e))?;
        let wrapper = staging.path().join("x");
        if let Err(e) = unpack_tar_gz(&archive, &wrapper, &keep) {
            let _ = fs::remove_file(&archive);
            return Err(e);
        }
        let inner = wrapper.join(source.prefix());
        if !inner.is_dir() {
            let _ = fs::remove_file(&archive);
            return Err(ProjectError::Archive {
                path: archive,
                reason: format!("holds no folder {prefix} (is it {}?)", source.url),
            });
        }
        let marker = serde_json::to_vec_pretty(&marker_of(source)).unwrap_or_default();
        write_atomic(&inner.join(MARKER), |w| w.write_all(&marker))?;
        if dir.exists() {
            fs::remove_dir_all(&dir).map_err(|e| ProjectError::io(&dir, e))?;
        }
        fs::rename(&inner, &dir).map_err(|e| ProjectError::io(&dir, e))?;
        sync_dir(&parent);
        Ok(dir)
    }
}

fn marker_of(source: &SourceEntry) -> Marker {
    Marker {
        archive: source.archive_name(),
        paths: source.paths.clone(),
    }
}

/// The toolkit's cache folder: `$VPR_CACHE`, else `$XDG_CACHE_HOME/vpr-toolkit`, else
/// `~/.cache/vpr-toolkit` (as `cargo xtask setup` decides it). `None` without a home folder.
///
/// `vpr_descriptors::onnx::runtime::cache_dir` repeats these lines: that crate must not depend
/// on this one (a technique crate used alone pulls in no dataset code), and `xtask` links
/// neither.
pub fn cache_dir() -> Option<PathBuf> {
    let var = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    var("VPR_CACHE")
        .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("vpr-toolkit")))
        .or_else(|| var("HOME").map(|h| h.join(".cache").join("vpr-toolkit")))
}
