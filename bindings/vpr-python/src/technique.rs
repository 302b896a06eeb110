//! `vpr_toolkit.Technique`: a technique from its kind and parameters or from a manifest entry,
//! fitted when it learns, describing images into float32 rows and scoring them.

use std::path::PathBuf;

use image::DynamicImage;
use ndarray::Array2;
use numpy::{IntoPyArray, PyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use serde_json::Value;
use vpr_descriptors::describe_all;
use vpr_descriptors::learn::{Learned, NoProgress, Progress, Training};
use vpr_descriptors::spec::TechniqueSpec;
use vpr_pipeline::{Built, build_alone};

use crate::arrays::{self, Source};
use crate::error::{Error, Result};

/// A place-recognition technique: `Technique("hog")`, `Technique("sad", size=64)`,
/// `Technique("onnx", model="net.onnx", ...)` or `Technique.from_manifest("cohog-128")`.
///
/// A technique that learns (DenseVLAD's vocabulary and whitening, an ONNX `vlad` pooling or
/// whitening) is made unfitted; `fit(images)` returns the fitted technique.
#[pyclass(frozen, module = "vpr_toolkit", name = "Technique")]
pub struct PyTechnique {
    /// Its name: the manifest entry's, or the kind.
    name: String,
    /// What it was made from, kept for `fit`.
    spec: TechniqueSpec,
    /// `None` until a technique that learns is fitted.
    built: Option<Built>,
}

/// A spec's kind name, for messages.
fn kind_of(spec: &TechniqueSpec) -> &'static str {
    match spec {
        TechniqueSpec::Sad(_) => "sad",
        TechniqueSpec::Hog(_) => "hog",
        TechniqueSpec::CoHog(_) => "cohog",
        TechniqueSpec::DenseVlad(_) => "densevlad",
        TechniqueSpec::Onnx(_) => "onnx",
        TechniqueSpec::VprBenchPrecomputed(_) => "vpr-bench-precomputed",
    }
}

/// The keyword arguments as one JSON object (`None`: no arguments).
fn params_object(
    params: Option<&Bound<'_, PyDict>>,
    what: &str,
) -> Result<serde_json::Map<String, Value>> {
    let Some(params) = params else {
        return Ok(serde_json::Map::new());
    };
    pythonize::depythonize(params).map_err(|e| Error::value(format!("{what}: parameters: {e}")))
}

impl PyTechnique {
    /// The built technique, or an error saying how to fit it.
    fn built(&self) -> Result<&Built> {
        self.built.as_ref().ok_or_else(|| {
            Error::value(format!(
                "technique `{}` learns from training images: call fit(images) first",
                self.name
            ))
        })
    }

    /// The technique itself (an ONNX network is loaded on first use).
    fn technique(&self) -> Result<&dyn vpr_descriptors::Technique> {
        Ok(self.built()?.technique(&self.name)?)
    }

    /// A technique called `name` from `spec`, built unless it learns (an unpinned ONNX model
    /// is hashed, without the GIL).
    fn made(py: Python<'_>, name: String, spec: TechniqueSpec) -> Result<Self> {
        let built = py.detach(|| build_alone(&name, spec.clone(), None::<&Images<'_>>))?;
        Ok(PyTechnique { name, spec, built })
    }
}

#[pymethods]
impl PyTechnique {
    /// A technique of `kind` (`sad`, `hog`, `cohog`, `densevlad`, `onnx`) with `params` as a
    /// manifest entry gives them; unknown parameters are refused by name.
    #[new]
    #[pyo3(signature = (kind, **params))]
    fn new(py: Python<'_>, kind: &str, params: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let mut object = params_object(params, kind)?;
        if object.contains_key("kind") {
            return Err(Error::value("the kind is the first argument, not a parameter").into());
        }
        object.insert("kind".into(), Value::String(kind.to_owned()));
        let spec: TechniqueSpec = serde_json::from_value(Value::Object(object))
            .map_err(|e| Error::value(format!("technique `{kind}`: {e}")))?;
        Ok(Self::made(py, kind.to_owned(), spec)?)
    }

    /// The technique of the manifest entry `name`, with `overrides` on its parameters (as
    /// `vpr --set` gives them). The manifests are `manifests` (a folder of `techniques*.toml`),
    /// else `$VPR_MANIFESTS`, else the toolkit's own entries built into this module.
    #[staticmethod]
    #[pyo3(signature = (name, manifests = None, **overrides))]
    fn from_manifest(
        py: Python<'_>,
        name: &str,
        manifests: Option<PathBuf>,
        overrides: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let manifests = crate::manifests::read(manifests.as_deref())?;
        let entry = manifests.technique(name).map_err(Error::from)?;
        let overrides: toml::Table = match overrides {
            Some(o) => pythonize::depythonize(o)
                .map_err(|e| Error::value(format!("technique `{name}`: overrides: {e}")))?,
            None => toml::Table::new(),
        };
        let spec = vpr_pipeline::entry_spec(entry, &overrides).map_err(Error::from)?;
        Ok(Self::made(py, entry.name.clone(), spec)?)
    }

    /// The technique fitted on `images` (arrays or paths), a new value; this one is unchanged.
    /// A technique that learns nothing needs no fit, and is refused.
    fn fit(&self, py: Python<'_>, images: &Bound<'_, PyAny>) -> PyResult<Self> {
        if !self.spec.learns().any() {
            return Err(Error::value(format!(
                "technique `{}` learns nothing: use it without fit",
                self.name
            ))
            .into());
        }
        let args = arrays::image_args(images)?;
        if args.is_empty() {
            return Err(Error::value(format!(
                "technique `{}`: fit: no training images",
                self.name
            ))
            .into());
        }
        let sources = arrays::sources(&args);
        let built = py.detach(|| {
            let training = Images { sources: &sources };
            build_alone(&self.name, self.spec.clone(), Some(&training))
        })?;
        Ok(PyTechnique {
            name: self.name.clone(),
            spec: self.spec.clone(),
            built,
        })
    }

    /// `images` (a sequence of `(H, W, 3)` or `(H, W)` uint8 arrays, or paths) described into
    /// one float32 row each, in parallel and without the GIL: an `(N, dim)` array.
    fn describe<'py>(
        &self,
        py: Python<'py>,
        images: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let args = arrays::image_args(images)?;
        let sources = arrays::sources(&args);
        // Without the GIL from here: an ONNX network is loaded on its first use.
        let rows: Array2<f32> = py.detach(|| {
            let label = |i: usize| format!("image {i}");
            describe_all(
                self.technique()?,
                sources.len(),
                |i| sources[i].load(&label(i)),
                &|| {},
            )
        })?;
        Ok(rows.into_pyarray(py))
    }

    /// The `(Q, R)` similarity of query rows `queries` `(Q, dim)` against reference rows
    /// `refs` `(R, dim)` (float32, any layout, not copied), by the technique's own matching.
    fn similarity<'py>(
        &self,
        py: Python<'py>,
        queries: &Bound<'py, PyAny>,
        refs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let q = arrays::matrix(queries, "queries")?;
        let r = arrays::matrix(refs, "refs")?;
        let (q, r) = (q.as_array(), r.as_array());
        let m = py.detach(|| -> Result<_> { Ok(self.technique()?.similarity(q, r)?) })?;
        Ok(m.into_pyarray(py))
    }

    /// Its name: the manifest entry's, or its kind.
    #[getter]
    fn name(&self) -> &str {
        &self.name
    }

    /// Its kind: `sad`, `hog`, `cohog`, `densevlad` or `onnx`.
    #[getter]
    fn kind(&self) -> &'static str {
        kind_of(&self.spec)
    }

    /// Whether it learns from training images.
    #[getter]
    fn learns(&self) -> bool {
        self.spec.learns().any()
    }

    /// Whether it can describe images: it learns nothing, or it has been fitted.
    #[getter]
    fn fitted(&self) -> bool {
        self.built.is_some()
    }

    /// The length of one image's row (an ONNX network is loaded for it); a `ValueError` while
    /// a technique that learns is unfitted.
    #[getter]
    fn dim(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(py.detach(|| -> Result<usize> { Ok(self.technique()?.dim()) })?)
    }

    /// Everything that determines its descriptors (validated parameters, learned state's
    /// checksums, the code's version) as JSON text: equal fingerprints, equal descriptors. A
    /// `ValueError` while a technique that learns is unfitted.
    #[getter]
    fn fingerprint(&self) -> PyResult<String> {
        Ok(self.built()?.fingerprint().to_string())
    }

    fn __repr__(&self) -> String {
        let state = match (self.learns(), self.fitted()) {
            (true, false) => ", unfitted",
            _ => "",
        };
        format!("Technique({:?}, kind={:?}{state})", self.name, self.kind())
    }
}

/// Training images handed in from Python: each decoded (or its pixels copied) only when a fit
/// reads it, nothing kept between calls.
struct Images<'a> {
    sources: &'a [Source<'a>],
}

impl Training for Images<'_> {
    type Error = Error;

    fn n_images(&self) -> usize {
        self.sources.len()
    }

    fn load(&self, i: usize) -> Result<DynamicImage> {
        self.sources[i].load(&format!("training image {i}"))
    }

    fn learned(
        &self,
        _part: Learned,
        _identity: Value,
        learn: &mut dyn FnMut() -> Result<Array2<f32>>,
    ) -> Result<Array2<f32>> {
        learn()
    }

    fn start(&self, _len: usize, _label: &str) -> Box<dyn Progress> {
        Box::new(NoProgress)
    }

    fn say(&self, _line: &str) {}
}
