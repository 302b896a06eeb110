//! What every command shares: where the data and manifests are, and whether to be quiet.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use vpr_project::{Manifests, Upstream};

/// The `[[source]]` holding VPR-Bench's ground truth and precomputed matrices.
pub const VPR_BENCH_SOURCE: &str = "vpr-bench";

/// Settings common to all commands.
#[derive(Debug)]
pub struct Context {
    /// Folder holding the datasets.
    pub data_root: PathBuf,
    /// The artifact store.
    pub store: vpr_project::ArtifactStore,
    manifests: Option<PathBuf>,
    /// No progress bars or summaries.
    pub quiet: bool,
}

impl Context {
    /// Settings from the command line; names the ONNX Runtime library for the process (see
    /// [`vpr_pipeline::name_onnx_runtime`]).
    pub fn new(
        data_root: PathBuf,
        artifacts: PathBuf,
        manifests: Option<PathBuf>,
        quiet: bool,
    ) -> Self {
        vpr_pipeline::name_onnx_runtime();
        Context {
            data_root,
            store: vpr_project::ArtifactStore::new(artifacts),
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

    /// The folder of VPR-Bench's files: `given` (`--vpr-bench-dir`, `VPR_BENCH_DIR`), else where
    /// `vpr data source vpr-bench` unpacks VPR-Bench's archive in the cache.
    pub fn vpr_bench_dir(&self, given: Option<&Path>) -> PathBuf {
        if let Some(dir) = given {
            return dir.to_owned();
        }
        let cached = self.manifests().ok().and_then(|m| {
            let source = m.source(VPR_BENCH_SOURCE).ok()?.clone();
            Some(self.upstream()?.unpacked_dir(&source))
        });
        cached.unwrap_or_else(|| PathBuf::from("vpr-bench"))
    }

    /// Where public sources are downloaded and unpacked (the cache), the mirror of their
    /// archives (`VPR_UPSTREAM_MIRROR`) and how long a download may stall
    /// (`VPR_DOWNLOAD_TIMEOUT`, seconds, 60 by default); `None` when there is no cache folder.
    pub fn upstream(&self) -> Option<Upstream> {
        let var = |name: &str| std::env::var(name).ok().filter(|v| !v.is_empty());
        let mut options = vpr_project::download::DownloadOptions::default();
        if let Some(secs) = var("VPR_DOWNLOAD_TIMEOUT").and_then(|v| v.parse::<f64>().ok())
            && secs.is_finite()
            && secs > 0.0
        {
            options.stall_timeout = std::time::Duration::from_secs_f64(secs.min(86_400.0));
            options.connect_timeout = options.stall_timeout;
        }
        Some(Upstream {
            cache: vpr_project::upstream::cache_dir()?,
            mirror: var("VPR_UPSTREAM_MIRROR"),
            options,
        })
    }

    /// The pipeline on this context's data root and store, with VPR-Bench's files in
    /// [`Context::vpr_bench_dir`] of `vpr_bench`, reporting on stderr.
    pub fn pipeline(&self, vpr_bench: Option<&Path>) -> vpr_pipeline::Pipeline {
        vpr_pipeline::Pipeline::new(
            self.data_root.clone(),
            self.store.clone(),
            self.vpr_bench_dir(vpr_bench),
        )
        .with_observer(crate::progress::Bars { quiet: self.quiet })
    }

    /// Prints a summary line on stderr unless quiet.
    pub fn say(&self, line: impl AsRef<str>) {
        if !self.quiet {
            eprintln!("{}", line.as_ref());
        }
    }
}
