//! The multi-hot labels of an experiment's datasets: which (base, candidate) fusions localise
//! each query, computed from the similarity matrices and stored.

use serde_json::json;
use vpr_labels::{Labels, label};
use vpr_project::ArtifactKey;

use crate::Result;
use crate::experiment::ExperimentRun;
use crate::stage::StageDataset;

/// Bumped whenever the labels' definition changes.
const LABELS_VERSION: u32 = 1;

impl ExperimentRun<'_> {
    /// The labels of one dataset, from its (stored or computed) similarity matrices; stored.
    pub fn labels(&self, sd: &StageDataset) -> Result<Labels> {
        let exp = &self.experiment;
        let base = self.similarity(sd, &exp.base)?;
        let candidates = exp
            .candidates
            .iter()
            .map(|t| Ok((t.name.as_str(), self.similarity(sd, t)?)))
            .collect::<Result<Vec<_>>>()?;
        let views: Vec<_> = candidates.iter().map(|(n, m)| (*n, m.view())).collect();
        let labels = label((&exp.base.name, base.view()), &views, sd.ds.ground_truth())?;
        let determinants = json!({
            "version": LABELS_VERSION,
            "base": exp.base.name,
            "candidates": labels.candidates,
            // The dataset's identity covers its ground truth's rows (not the file's bytes, which
            // differ between a pickle numpy wrote and one the toolkit derived).
            "dataset": sd.checksum,
        });
        let key = |kind: &str| ArtifactKey::new(sd.ds.name(), "labels", kind, &determinants);
        let store = self.pipeline.store();
        store.save_array(&key("pairs"), &labels.pairs)?;
        store.save_array(&key("alone"), &labels.alone)?;
        store.save_array(&key("all-fused"), &labels.all_fused)?;
        Ok(labels)
    }
}
