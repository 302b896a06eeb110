//! `vpr_toolkit`: the toolkit from Python. Techniques describe numpy images (or files) into
//! float32 rows and score them, matrices fuse by multi-process fusion, VPR-Bench's metrics
//! evaluate them, and the complementarity classifier and the online path run as in `vpr`; the
//! same Rust code as the command line, so the numbers are the same bit for bit.
//!
//! Arrays pass as ndarray views of numpy's memory (float32 matrices of any layout, never
//! copied); an image array's pixels are copied once, into the buffer the `image` crate owns.
//! numpy's borrow flags keep Rust code from writing an array the module reads, but not Python
//! code: an array must not be changed by another thread while a call reads it.
//! Every call that takes long releases the GIL, and the libraries' errors are raised as
//! `ValueError`, or `OSError` for a file that cannot be read, with the libraries' messages.
//!
//! Built with maturin (`cargo xtask python`); `vpr_toolkit.pyi` beside `pyproject.toml` holds
//! the types and is packed into the wheel. The example, run in CI as
//! `examples/python/quickstart.py` (a Rust doctest cannot load the module):
//!
//! ```python
//! import vpr_toolkit as vt
//!
//! dataset = vt.Dataset("../shared/datasets/corridor")
//! hog, sad = vt.Technique.from_manifest("hog"), vt.Technique("sad")
//! s = [t.similarity(t.describe(dataset.queries), t.describe(dataset.refs)) for t in (hog, sad)]
//! print(vt.recall_at_n(vt.mpf(*s), dataset.ground_truth, [1]))
//! ```

mod arrays;
mod classifier;
mod dataset;
mod error;
mod fusion;
mod localize;
mod manifests;
mod metrics;
mod technique;

use std::path::PathBuf;

use pyo3::prelude::*;

/// The module's Rust allocations go to mimalloc rather than the C library's malloc: inside a
/// Python process glibc hands a freed large buffer (an image's pixels, a technique's working
/// arrays) back to the system, so every call page-faulted its buffers in again, 0.4 ms of the
/// 1.8 ms a 512×512 HOG description took; mimalloc keeps freed pages for the next call.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The names of the technique entries in `manifests` (else `$VPR_MANIFESTS`, else the built-in
/// entries) that describe images: what `Technique.from_manifest` takes (VPR-Bench's precomputed
/// matrices are left out).
#[pyfunction]
#[pyo3(signature = (manifests = None))]
fn technique_names(manifests: Option<PathBuf>) -> PyResult<Vec<String>> {
    let manifests = manifests::read(manifests.as_deref())?;
    Ok(manifests
        .techniques()
        .iter()
        .filter(|t| t.kind != vpr_project::TechniqueKind::VprBenchPrecomputed)
        .map(|t| t.name.clone())
        .collect())
}

#[pymodule]
fn vpr_toolkit(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // ONNX techniques load ONNX Runtime from $ORT_DYLIB_PATH or the toolkit's cache, as `vpr`.
    vpr_pipeline::name_onnx_runtime();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<technique::PyTechnique>()?;
    m.add_class::<dataset::PyDataset>()?;
    m.add_class::<classifier::PyClassifier>()?;
    m.add_class::<localize::PyDatabase>()?;
    m.add_class::<localize::PyLocalizer>()?;
    m.add_function(wrap_pyfunction!(technique_names, m)?)?;
    m.add_function(wrap_pyfunction!(fusion::mpf, m)?)?;
    m.add_function(wrap_pyfunction!(fusion::mpf_top_k, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::read_ground_truth, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::recall_at_n, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::pr_auc, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::recall_at_100p, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::pair_labels, m)?)?;
    Ok(())
}
