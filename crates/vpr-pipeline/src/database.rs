//! The online path's two ends in the pipeline: a reference database written from an
//! experiment, and the techniques a database needs built again for `localize`.

use std::path::Path;

use vpr_data::DatasetRole;
use vpr_localize::{Database, Index, Provenance, References};
use vpr_project::{DatasetEntry, Manifests};

use crate::evaluation::{Model, best_average_pair};
use crate::experiment::{DatasetData, ExperimentRun, OpenDataset};
use crate::learned::Training;
use crate::stage::Side;
use crate::technique::Techniques;
use crate::{Pipeline, PipelineError, Result};

impl ExperimentRun<'_> {
    /// The dataset a database is built on when none is named: the experiment's first unseen
    /// dataset, else its last one.
    pub fn default_database_dataset(&self) -> Result<&DatasetEntry> {
        let exp = &self.experiment;
        exp.datasets
            .iter()
            .find(|(_, role)| *role == DatasetRole::Unseen)
            .or(exp.datasets.last())
            .map(|(entry, _)| entry)
            .ok_or_else(|| PipelineError::Database {
                reason: "the experiment has no dataset".into(),
            })
    }

    /// Writes the reference database of `entry` to `out`: every technique's reference
    /// descriptors (the base, the features technique, the candidates), the trained model, and the
    /// best average pair as the static pair.
    pub fn write_database(
        &self,
        data: &[DatasetData<'_>],
        model: &Model,
        entry: &DatasetEntry,
        out: &Path,
    ) -> Result<Index> {
        let exp = &self.experiment;
        let sd = self.pipeline.open_dataset(entry)?;
        let mut techniques = vec![&exp.base];
        if exp.features.name != exp.base.name {
            techniques.push(&exp.features);
        }
        techniques.extend(&exp.candidates);
        let mut chosen = Vec::new();
        for t in &techniques {
            let built = self.built(t)?;
            if built.is_precomputed() {
                return Err(PipelineError::Database {
                    reason: format!(
                        "technique `{}` is a VPR-Bench import (scores of VPR-Bench's queries only): the online path needs techniques that describe images",
                        t.name
                    ),
                });
            }
            chosen.push((t.name.as_str(), built));
        }
        // The dataset may be one the experiment has not described: networks run once.
        self.pipeline.describe_together(&sd, &chosen, Side::Ref)?;
        let mut described = Vec::new();
        for t in techniques {
            let built = self.built(t)?;
            let refs = self.pipeline.descriptors(&sd, &t.name, built, Side::Ref)?;
            described.push((t.name.as_str(), built.fingerprint(), refs));
        }
        let refs: Vec<References<'_>> = described
            .iter()
            .map(|(name, fingerprint, refs)| References {
                name,
                fingerprint: fingerprint.clone(),
                descriptors: refs.view(),
            })
            .collect();
        let candidates = self.candidate_names();
        let static_pair = candidates[best_average_pair(data, candidates.len())].clone();
        let provenance = Provenance {
            experiment: exp.params.name.clone(),
            dataset: entry.name.clone(),
            dataset_checksum: sd.checksum.clone(),
            base: exp.base.name.clone(),
            features: exp.features.name.clone(),
            candidates,
            static_pair,
        };
        Ok(Database::write(out, provenance, &refs, &model.bytes)?)
    }
}

impl Pipeline {
    /// Builds every technique of database `db` from `manifests`. A technique that learns (its
    /// vocabulary, its whitening) finds in the store, or learns again, what the database's
    /// experiment learned: the experiment's combined datasets are opened only when one does.
    pub fn database_techniques(&self, db: &Database, manifests: &Manifests) -> Result<Techniques> {
        let entries = db
            .index
            .techniques
            .iter()
            .map(|t| {
                manifests
                    .technique(&t.name)
                    .map_err(|e| PipelineError::DatabaseNeeds {
                        db: db.dir.clone(),
                        what: format!("technique `{}`", t.name),
                        error: Box::new(e.into()),
                    })
            })
            .collect::<Result<Vec<_>>>()?;
        // Each technique is built once: the ones that learn from the experiment's training
        // split, the others without it.
        let mut techniques = Techniques::default();
        let mut learned = Vec::new();
        for entry in entries {
            if crate::technique::entry_spec(entry, &toml::Table::new())?
                .learns()
                .any()
            {
                learned.push(entry);
            } else {
                techniques.insert(
                    &entry.name,
                    self.build(entry, &toml::Table::new(), &Training::None)?,
                );
            }
        }
        if learned.is_empty() {
            techniques.share_networks();
            return Ok(techniques);
        }
        let experiment = manifests.experiment(&db.index.experiment).map_err(|e| {
            PipelineError::DatabaseNeeds {
                db: db.dir.clone(),
                what: format!(
                    "experiment `{}`, which its learned techniques learned from",
                    db.index.experiment
                ),
                error: Box::new(e.into()),
            }
        })?;
        let combined = experiment
            .datasets
            .iter()
            .filter(|(_, role)| *role == DatasetRole::Combined);
        let datasets = OpenDataset::open_all(self, combined)?;
        let training = Training::experiment(&experiment, &datasets);
        for entry in learned {
            techniques.insert(
                &entry.name,
                self.build(entry, &toml::Table::new(), &training)?,
            );
        }
        techniques.share_networks();
        Ok(techniques)
    }
}
