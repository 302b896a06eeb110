//! `vpr_toolkit.Classifier`: the complementarity classifier `vpr train` exports, predicting in
//! pure Rust which candidate to fuse with the base.

use std::path::PathBuf;

use ndarray::{Array1, Array2, Axis};
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use vpr_classifier::Classifier;
use vpr_classifier::features::difference_features;

use crate::error::{Error, Result};

/// The largest model file read (a model of the paper's shape is a few hundred KiB).
const MAX_MODEL_BYTES: u64 = 1 << 30;

/// A trained classifier: `Classifier.load(path)` of the `model-*.safetensors` file `vpr train`
/// stores.
#[pyclass(frozen, module = "vpr_toolkit", name = "Classifier")]
pub struct PyClassifier {
    model: Classifier,
    path: PathBuf,
}

/// One descriptor or a stack of them.
#[derive(FromPyObject)]
enum Rows<'py> {
    One(PyReadonlyArray1<'py, f32>),
    Many(PyReadonlyArray2<'py, f32>),
}

/// A query and a reference argument: one descriptor each, or as many rows of each.
enum Pair<'py> {
    One(PyReadonlyArray1<'py, f32>, PyReadonlyArray1<'py, f32>),
    Many(PyReadonlyArray2<'py, f32>, PyReadonlyArray2<'py, f32>),
}

/// `query` and `reference` checked to be both 1-d, or both 2-d of as many rows.
fn pair<'py>(query: &Bound<'py, PyAny>, reference: &Bound<'py, PyAny>) -> Result<Pair<'py>> {
    let rows = |obj: &Bound<'py, PyAny>, what: &str| {
        obj.extract::<Rows<'py>>().map_err(|_| {
            Error::value(format!(
                "{what}: expected a 1-d or 2-d float32 array of base descriptors (convert with .astype(numpy.float32))"
            ))
        })
    };
    match (rows(query, "query")?, rows(reference, "reference")?) {
        (Rows::One(q), Rows::One(r)) => Ok(Pair::One(q, r)),
        (Rows::Many(q), Rows::Many(r)) if q.as_array().nrows() == r.as_array().nrows() => {
            Ok(Pair::Many(q, r))
        }
        _ => Err(Error::value(
            "query and reference: give one descriptor each (1-d) or as many rows of each (2-d)",
        )),
    }
}

impl PyClassifier {
    /// The logits of each query row with its reference row, as `vpr predict` computes them
    /// (one matrix product for all rows), without the GIL.
    fn logits_of(
        &self,
        py: Python<'_>,
        query: ndarray::ArrayView2<'_, f32>,
        reference: ndarray::ArrayView2<'_, f32>,
    ) -> Result<Array2<f32>> {
        let pairs: Vec<(usize, usize)> = (0..query.nrows()).map(|i| (i, i)).collect();
        let (pca, difference) = (&self.model.pca, self.model.config.difference);
        py.detach(|| {
            let features = difference_features(pca, difference, query, reference, &pairs)?;
            Ok(self.model.logits_batch(features.view()))
        })
    }
}

#[pymethods]
impl PyClassifier {
    /// Reads a model `vpr train` exported (safetensors: PCA, weights, configuration).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let bytes = vpr_data::dataset::read_bounded(&path, MAX_MODEL_BYTES, "a model")
            .map_err(Error::from)?;
        let model = Classifier::from_bytes(&path, &bytes).map_err(Error::from)?;
        Ok(PyClassifier { model, path })
    }

    /// The chosen candidate (an index into `candidates`) for a query's base descriptor and its
    /// top-1 reference's: an int for 1-d arguments (as `vpr localize` chooses, one
    /// matrix–vector product per layer), an int64 array for `(N, D)` rows of each (as `vpr
    /// predict` chooses, one matrix product for all; the two can differ in the last bit of a
    /// logit, so at an exact near-tie).
    fn predict<'py>(
        &self,
        py: Python<'py>,
        query: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        Ok(match pair(query, reference)? {
            Pair::One(q, r) => {
                let chosen = self
                    .model
                    .predict(q.as_array(), r.as_array())
                    .map_err(Error::from)?;
                chosen.into_pyobject(py)?.into_any()
            }
            Pair::Many(q, r) => {
                let logits = self.logits_of(py, q.as_array(), r.as_array())?;
                let chosen: Array1<i64> = logits
                    .outer_iter()
                    .map(|l| self.model.choose(l) as i64)
                    .collect();
                chosen.into_pyarray(py).into_any()
            }
        })
    }

    /// The network's outputs (logits, one per candidate and the "none" output if trained with
    /// one) for rows of query and reference descriptors: `(N, outputs)` float32.
    fn logits<'py>(
        &self,
        py: Python<'py>,
        query: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let logits = match pair(query, reference)? {
            Pair::One(q, r) => self.logits_of(
                py,
                q.as_array().insert_axis(Axis(0)),
                r.as_array().insert_axis(Axis(0)),
            )?,
            Pair::Many(q, r) => self.logits_of(py, q.as_array(), r.as_array())?,
        };
        Ok(logits.into_pyarray(py))
    }

    /// The base technique it was trained for.
    #[getter]
    fn base(&self) -> &str {
        &self.model.config.base
    }

    /// The candidates, in output order.
    #[getter]
    fn candidates(&self) -> Vec<String> {
        self.model.config.candidates.clone()
    }

    /// The length of the base descriptors it takes.
    #[getter]
    fn input_dim(&self) -> usize {
        self.model.pca.input_dim()
    }

    fn __repr__(&self) -> String {
        format!(
            "Classifier({:?}, base={:?}, candidates={:?})",
            self.path.display().to_string(),
            self.model.config.base,
            self.model.config.candidates
        )
    }
}
