//! The describe and similarity stages: descriptors and similarity matrices computed once and
//! kept in the artifact store, keyed by what determines them.

use std::path::Path;

use ndarray::Array2;
use serde_json::json;
use vpr_data::{Dataset, content_checksum, read_precomputed};
use vpr_descriptors::{Technique, describe_all, describe_all_together};
use vpr_project::{ArtifactKey, DatasetEntry};

use crate::technique::Built;
use crate::{Pipeline, PipelineError, Result};

/// Which images of a dataset (`query` or `ref` in records and on the command line).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// The query images.
    Query,
    /// The reference images.
    Ref,
}

impl Side {
    /// The side as records and the command line spell it: `query` or `ref`.
    pub fn name(self) -> &'static str {
        match self {
            Side::Query => "query",
            Side::Ref => "ref",
        }
    }

    /// Its images in a sentence: `queries` or `references`.
    pub fn images(self) -> &'static str {
        match self {
            Side::Query => "queries",
            Side::Ref => "references",
        }
    }
}

/// A dataset opened for the stages, with the checksum that keys its artifacts.
pub struct StageDataset {
    /// The dataset.
    pub ds: Dataset,
    /// Its content checksum.
    pub checksum: String,
}

impl StageDataset {
    /// Opens a dataset folder and computes its content checksum.
    pub fn open(dir: &Path, gaps: vpr_data::Gaps) -> Result<Self> {
        let ds = Dataset::open_with(dir, gaps)?;
        let checksum = content_checksum(dir)?;
        Ok(StageDataset { ds, checksum })
    }
}

/// Bumped whenever what keys a kept content checksum changes.
const KEPT_CHECKSUM_VERSION: u32 = 1;

impl Pipeline {
    /// Opens a dataset folder with its content checksum, as [`StageDataset::open`], but the
    /// checksum is kept in the store by the stamp of the dataset's files
    /// ([`vpr_data::dataset::files_stamp`]: paths, sizes, modification times), so that a
    /// folder whose files were not rewritten is not decoded again. A store that cannot keep
    /// it (read-only) only costs the decoding.
    pub fn open_dataset_dir(&self, dir: &Path, gaps: vpr_data::Gaps) -> Result<StageDataset> {
        let ds = Dataset::open_with(dir, gaps)?;
        let files = ds.queries().iter().chain(ds.refs());
        let files = files.map(|p| p.as_path()).chain([ds.ground_truth().path()]);
        let key = ArtifactKey::new(
            ds.name(),
            "_dataset",
            "content-checksum",
            &json!({
                "stamp": vpr_data::dataset::files_stamp(files)?,
                "definition": vpr_data::dataset::CONTENT_CHECKSUM_VERSION,
                "version": KEPT_CHECKSUM_VERSION,
            }),
        );
        let kept = self.store().load_bytes(&key, "txt")?;
        if let Some(checksum) = kept.and_then(|b| String::from_utf8(b).ok())
            && checksum.len() == 64
            && checksum.bytes().all(|b| b.is_ascii_hexdigit())
        {
            return Ok(StageDataset { ds, checksum });
        }
        let checksum = content_checksum(dir)?;
        if let Err(e) = self.store().save_bytes(&key, "txt", checksum.as_bytes()) {
            tracing::debug!(error = %e, "content checksum not kept");
        }
        Ok(StageDataset { ds, checksum })
    }

    /// Opens a manifest dataset under the data root, saying how to fetch it when it is missing.
    pub fn open_dataset(&self, entry: &DatasetEntry) -> Result<StageDataset> {
        self.open_dataset_dir(&self.data_root().join(&entry.folder), entry.gaps())
            .map_err(|e| PipelineError::Dataset {
                dataset: entry.name.clone(),
                how: entry.how_to_get(),
                error: Box::new(e),
            })
    }

    /// The artifact key of a technique's descriptors of one side of a dataset.
    fn descriptors_key(sd: &StageDataset, name: &str, built: &Built, side: Side) -> ArtifactKey {
        let kind = match side {
            Side::Query => "query-descriptors",
            Side::Ref => "ref-descriptors",
        };
        ArtifactKey::new(
            sd.ds.name(),
            name,
            kind,
            &json!({ "technique": built.fingerprint(), "dataset": sd.checksum }),
        )
    }

    /// The artifact key of a (describing) technique's similarity matrix on a dataset.
    fn similarity_key(sd: &StageDataset, name: &str, built: &Built) -> ArtifactKey {
        ArtifactKey::new(
            sd.ds.name(),
            name,
            "similarity",
            &json!({ "technique": built.fingerprint(), "dataset": sd.checksum }),
        )
    }

    /// Whether the store holds a describing technique's similarity matrix on `sd` (see
    /// [`vpr_project::ArtifactStore::holds`]); always `false` for a VPR-Bench import.
    pub fn holds_similarity(&self, sd: &StageDataset, name: &str, built: &Built) -> Result<bool> {
        if built.is_precomputed() {
            return Ok(false);
        }
        Ok(self
            .store()
            .holds(&Self::similarity_key(sd, name, built), "npy")?)
    }

    /// Describes one side of a dataset with several techniques at once and stores each one's
    /// descriptors, as [`descriptors`](Self::descriptors) would one by one: techniques that read
    /// one network run it once per batch ([`describe_all_together`]). Those whose descriptors
    /// the store holds are left out; with fewer than two left, nothing runs here.
    pub fn describe_together(
        &self,
        sd: &StageDataset,
        techniques: &[(&str, &Built)],
        side: Side,
    ) -> Result<()> {
        let mut missing = Vec::new();
        for &(name, built) in techniques {
            let key = Self::descriptors_key(sd, name, built, side);
            if !self.store().holds(&key, "npy")? {
                missing.push((name, built, key));
            }
        }
        if missing.len() < 2 {
            return Ok(());
        }
        let (paths, what) = match side {
            Side::Query => (sd.ds.queries(), "queries"),
            Side::Ref => (sd.ds.refs(), "refs"),
        };
        let chosen = missing
            .iter()
            .map(|(name, built, _)| built.technique(name))
            .collect::<Result<Vec<&dyn Technique>>>()?;
        let names: Vec<&str> = missing.iter().map(|(name, ..)| *name).collect();
        let ticks = paths.len() * vpr_descriptors::count_passes(&chosen);
        let bar = self
            .observer()
            .start(ticks as u64, &format!("{} {what}", names.join("+")));
        let load = |i: usize| -> Result<_> { Ok(vpr_data::dataset::load_image(&paths[i])?) };
        let described = describe_all_together(&chosen, paths.len(), load, &|| bar.inc())?;
        bar.finish();
        for ((_, _, key), rows) in missing.iter().zip(&described) {
            self.store().save_array(key, rows)?;
        }
        Ok(())
    }

    /// Computes and stores the descriptors of one side of a dataset unless the store holds them
    /// (which are then not read).
    pub fn ensure_descriptors(
        &self,
        sd: &StageDataset,
        name: &str,
        built: &Built,
        side: Side,
    ) -> Result<()> {
        let key = Self::descriptors_key(sd, name, built, side);
        if !self.store().holds(&key, "npy")? {
            self.descriptors(sd, name, built, side)?;
        }
        Ok(())
    }

    /// The descriptors of one side of a dataset, from the store or computed.
    pub fn descriptors(
        &self,
        sd: &StageDataset,
        name: &str,
        built: &Built,
        side: Side,
    ) -> Result<Array2<f32>> {
        let (paths, what) = match side {
            Side::Query => (sd.ds.queries(), "queries"),
            Side::Ref => (sd.ds.refs(), "refs"),
        };
        let key = Self::descriptors_key(sd, name, built, side);
        self.store()
            .get_or_compute(&key, || -> Result<Array2<f32>> {
                let bar = self
                    .observer()
                    .start(paths.len() as u64, &format!("{name} {what}"));
                let load =
                    |i: usize| -> Result<_> { Ok(vpr_data::dataset::load_image(&paths[i])?) };
                let tick = || bar.inc();
                let out = describe_all(built.technique(name)?, paths.len(), load, &tick)?;
                bar.finish();
                Ok(out)
            })
    }

    /// The query×reference similarity matrix of a technique on a dataset, from the store or
    /// computed (describing what is not yet described).
    pub fn similarity(&self, sd: &StageDataset, name: &str, built: &Built) -> Result<Array2<f32>> {
        if let Built::Precomputed { path, .. } = built {
            let source = vpr_data::dataset::file_sha256(path)?;
            let key = ArtifactKey::new(
                sd.ds.name(),
                name,
                "similarity",
                &json!({ "source": source }),
            );
            return self.store().get_or_compute(&key, || -> Result<_> {
                let m = read_precomputed(path)?.similarity;
                sd.ds.check_matrix(path, m.nrows(), m.ncols())?;
                Ok(m)
            });
        }
        let key = Self::similarity_key(sd, name, built);
        if let Some(m) = self.store().load_array(&key)? {
            return Ok(m);
        }
        let q = self.descriptors(sd, name, built, Side::Query)?;
        let r = self.descriptors(sd, name, built, Side::Ref)?;
        let m = built.technique(name)?.similarity(q.view(), r.view())?;
        self.store().save_array(&key, &m)?;
        Ok(m)
    }
}
