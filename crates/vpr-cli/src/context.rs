//! What every command shares: where the data and manifests are, and whether to be quiet.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use vpr_data::Manifests;

/// Settings common to all commands.
#[derive(Debug)]
pub struct Context {
    /// Folder holding the datasets.
    pub data_root: PathBuf,
    /// The artifact store.
    pub store: vpr_data::ArtifactStore,
    manifests: Option<PathBuf>,
    /// No progress bars or summaries.
    pub quiet: bool,
}

impl Context {
    /// Settings from the command line.
    pub fn new(
        data_root: PathBuf,
        artifacts: PathBuf,
        manifests: Option<PathBuf>,
        quiet: bool,
    ) -> Self {
        Context {
            data_root,
            store: vpr_data::ArtifactStore::new(artifacts),
            manifests,
            quiet,
        }
    }

    /// The manifests folder: `--manifests`/`VPR_MANIFESTS`, else `./data-manifests`, else the
    /// one in the source tree this binary was built from.
    pub fn manifests_dir(&self) -> PathBuf {
        if let Some(dir) = &self.manifests {
            return dir.clone();
        }
        let local = Path::new("data-manifests");
        if local.is_dir() {
            return local.to_owned();
        }
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data-manifests")
    }

    /// Reads the dataset and technique manifests.
    pub fn manifests(&self) -> Result<Manifests> {
        let dir = self.manifests_dir();
        Manifests::read(&dir)
            .with_context(|| format!("cannot read the manifests in {}", dir.display()))
    }

    /// Prints a summary line on stderr unless quiet.
    pub fn say(&self, line: impl AsRef<str>) {
        if !self.quiet {
            eprintln!("{}", line.as_ref());
        }
    }
}
