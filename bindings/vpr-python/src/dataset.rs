//! `vpr_toolkit.Dataset`: a dataset folder in VPR-Bench's layout (or VPR-methods-evaluation's),
//! its images in the toolkit's order and its ground truth.

use std::path::PathBuf;

use numpy::PyArray1;
use pyo3::prelude::*;

use crate::error::Error;

/// A dataset folder: `query/` (or `queries/`), `ref/` (or `database/`) and its ground truth.
#[pyclass(frozen, module = "vpr_toolkit", name = "Dataset")]
pub struct PyDataset {
    ds: vpr_data::Dataset,
}

/// Paths as `str`, what numpy, Pillow and OpenCV all take.
fn strings(paths: &[PathBuf]) -> Vec<String> {
    paths.iter().map(|p| p.display().to_string()).collect()
}

#[pymethods]
impl PyDataset {
    /// Opens the dataset at `path`. With `allow_gaps`, ground truth past the last reference is
    /// dropped instead of refused (as `vpr --allow-gaps`).
    #[new]
    #[pyo3(signature = (path, allow_gaps = false))]
    fn new(path: PathBuf, allow_gaps: bool) -> PyResult<Self> {
        let gaps = if allow_gaps {
            vpr_data::Gaps::Allow
        } else {
            vpr_data::Gaps::Refuse
        };
        let ds = vpr_data::Dataset::open_with(&path, gaps).map_err(Error::from)?;
        Ok(PyDataset { ds })
    }

    /// Its name (the folder's).
    #[getter]
    fn name(&self) -> &str {
        self.ds.name()
    }

    /// The query images, in the toolkit's order (the rows of every similarity matrix).
    #[getter]
    fn queries(&self) -> Vec<String> {
        strings(self.ds.queries())
    }

    /// The reference images, in the toolkit's order (the columns).
    #[getter]
    fn refs(&self) -> Vec<String> {
        strings(self.ds.refs())
    }

    /// Per query, the indices of its correct references.
    #[getter]
    fn ground_truth<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArray1<i64>>> {
        crate::metrics::rows(py, self.ds.ground_truth())
    }

    fn __repr__(&self) -> String {
        format!(
            "Dataset({:?}, queries={}, refs={})",
            self.ds.root().display().to_string(),
            self.ds.n_queries(),
            self.ds.n_refs()
        )
    }
}
