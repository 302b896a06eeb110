//! The online path: `Database.open(path)` of a database `vpr index build` wrote, and
//! `Localizer(db).localize(image)`, one query as `vpr localize` prints it (with its `fusion`
//! and `ann` as `--fusion` and `--ann`).

use std::path::PathBuf;
use std::sync::Arc;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use vpr_descriptors::Technique;
use vpr_fusion::shortlist::Fusion;
use vpr_index::usearch::{Open, UsearchIndex};
use vpr_localize::{Database, Localizer};
use vpr_pipeline::{Pipeline, Techniques};
use vpr_project::ArtifactStore;

use crate::arrays;
use crate::error::{Error, Result};

/// A reference database: each technique's reference descriptors and the classifier.
#[pyclass(frozen, module = "vpr_toolkit", name = "Database")]
pub struct PyDatabase {
    db: Arc<Database>,
}

#[pymethods]
impl PyDatabase {
    /// Opens the database folder `vpr index build --out` wrote, checking every file against
    /// its index.
    #[staticmethod]
    fn open(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let db = py.detach(|| Database::open(&path)).map_err(|e| {
            // A folder that is not there is the operating system's error, as a missing file is.
            let e = Error::from(e);
            match path.try_exists() {
                Ok(false) => e.into_os(std::io::ErrorKind::NotFound),
                _ => e,
            }
        })?;
        Ok(PyDatabase { db: Arc::new(db) })
    }

    /// The experiment it was built for.
    #[getter]
    fn experiment(&self) -> &str {
        &self.db.index.experiment
    }

    /// The reference dataset's name.
    #[getter]
    fn dataset(&self) -> &str {
        &self.db.index.dataset
    }

    /// The base technique.
    #[getter]
    fn base(&self) -> &str {
        &self.db.index.base
    }

    /// The candidates, in the classifier's order.
    #[getter]
    fn candidates(&self) -> Vec<String> {
        self.db.index.candidates.clone()
    }

    /// How many references it holds.
    #[getter]
    fn n_refs(&self) -> usize {
        self.db.index.n_refs
    }

    fn __repr__(&self) -> String {
        format!(
            "Database({:?}, experiment={:?}, n_refs={})",
            self.db.dir.display().to_string(),
            self.db.index.experiment,
            self.db.index.n_refs
        )
    }
}

/// A database's techniques, built once, ready to localise query images.
#[pyclass(frozen, module = "vpr_toolkit", name = "Localizer")]
pub struct PyLocalizer {
    db: Arc<Database>,
    techniques: Techniques,
    /// How the chosen technique is fused with the base.
    fusion: Fusion,
    /// The base's HNSW index (`vpr index ann`), memory-mapped, and its path.
    ann: Option<(UsearchIndex, PathBuf)>,
}

/// `given`, else the environment variable `var`, else `default`: how `vpr` finds its folders.
fn folder(given: Option<PathBuf>, var: &str, default: &str) -> PathBuf {
    given
        .or_else(|| {
            std::env::var_os(var)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        })
        .unwrap_or_else(|| PathBuf::from(default))
}

impl PyLocalizer {
    /// Each technique by name (an ONNX network is loaded on first use).
    fn resolved(&self) -> Result<Vec<(&str, &dyn Technique)>> {
        self.techniques
            .iter()
            .map(|(name, built)| Ok((name, built.technique(name)?)))
            .collect()
    }

    /// The localizer of this call: the techniques bound to the database, their fingerprints
    /// checked once when this was made ([`Localizer::new_checked_before`]: a fingerprint hashes
    /// learned state, too slow to repeat per query).
    fn bound(&self) -> Result<Localizer<'_>> {
        let techniques = self.resolved()?;
        let lookup = |name: &str| find(&techniques, name);
        self.with_options(Localizer::new_checked_before(&self.db, lookup)?)
    }

    /// Checks every technique against the database (names, descriptor lengths, fingerprints)
    /// and the index against the fusion and the database's base.
    fn check(&self) -> Result<()> {
        let techniques = self.resolved()?;
        self.with_options(Localizer::new(&self.db, |name| find(&techniques, name))?)?;
        Ok(())
    }

    /// `localizer` with this one's fusion and index.
    fn with_options<'a>(&'a self, localizer: Localizer<'a>) -> Result<Localizer<'a>> {
        let localizer = localizer.with_fusion(self.fusion);
        Ok(match &self.ann {
            Some((index, path)) => localizer.with_index(index, path)?,
            None => localizer,
        })
    }
}

/// The technique called `name` among `techniques`.
fn find<'a>(techniques: &[(&str, &'a dyn Technique)], name: &str) -> Option<&'a dyn Technique> {
    techniques.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

#[pymethods]
impl PyLocalizer {
    /// Builds the database's techniques from the manifests (`manifests`, else `$VPR_MANIFESTS`,
    /// else the built-in entries), as `vpr localize` does. A technique that learned from the
    /// experiment's training split finds its learned state in the artifact store (`artifacts`,
    /// else `$VPR_ARTIFACTS`, else `./artifacts`), or learns it again from the datasets
    /// (`data_root`, else `$VPR_DATA_ROOT`, else `./data`). `fusion` is `"mpf"` (every
    /// reference) or `"shortlist:K"` (the chosen technique scores the base's K best only), and
    /// `ann` the base's HNSW index `vpr index ann` wrote, memory-mapped, for the shortlist, as
    /// `vpr localize --fusion --ann` take them.
    #[new]
    #[pyo3(signature = (db, *, manifests = None, artifacts = None, data_root = None, fusion = "mpf", ann = None))]
    fn new(
        py: Python<'_>,
        db: &PyDatabase,
        manifests: Option<PathBuf>,
        artifacts: Option<PathBuf>,
        data_root: Option<PathBuf>,
        fusion: &str,
        ann: Option<PathBuf>,
    ) -> PyResult<Self> {
        let fusion: Fusion = fusion.parse().map_err(Error::from)?;
        let manifests = crate::manifests::read(manifests.as_deref())?;
        let store = ArtifactStore::new(folder(artifacts, "VPR_ARTIFACTS", "artifacts"));
        let pipeline = Pipeline::new(
            folder(data_root, "VPR_DATA_ROOT", "data"),
            store,
            PathBuf::from("vpr-bench"),
        );
        let db = Arc::clone(&db.db);
        // Building and binding load the networks and may learn: without the GIL.
        let localizer = py.detach(|| -> Result<PyLocalizer> {
            let ann = match ann {
                Some(path) => Some((UsearchIndex::open(&path, Open::View)?, path)),
                None => None,
            };
            let techniques = pipeline.database_techniques(&db, &manifests)?;
            let localizer = PyLocalizer {
                db,
                techniques,
                fusion,
                ann,
            };
            // Every technique is checked against the database once, here.
            localizer.check()?;
            Ok(localizer)
        })?;
        Ok(localizer)
    }

    /// Localises one query image (an `(H, W, 3)` RGB or `(H, W)` grey uint8 array, or a path):
    /// the base, its top-1,
    /// the classifier's choice, the chosen technique, their fusion's `top` best references. A
    /// dict like a line of `vpr localize`: `chosen`, `top` (`ref_idx`, `score`), `times` (ms per
    /// step), and `query` for a path.
    #[pyo3(signature = (image, top = 5))]
    fn localize<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        top: i64,
    ) -> PyResult<Bound<'py, PyDict>> {
        let top = usize::try_from(top)
            .ok()
            .filter(|&k| k > 0)
            .ok_or_else(|| Error::value(format!("top: {top}: at least one reference")))?;
        let arg = arrays::image_arg(image, "image")?;
        let sources = arrays::sources(std::slice::from_ref(&arg));
        let localization = py.detach(|| -> Result<_> {
            let image = sources[0].load("image")?;
            Ok(self.bound()?.localize(&image, top)?)
        })?;
        let out = PyDict::new(py);
        if let arrays::ImageArg::Path(p) = &arg {
            out.set_item("query", p.display().to_string())?;
        }
        let line =
            pythonize::pythonize(py, &localization).map_err(|e| Error::value(e.to_string()))?;
        out.update(line.cast::<pyo3::types::PyMapping>()?)?;
        Ok(out)
    }
}
