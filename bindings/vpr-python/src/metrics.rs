//! Ground truth and the figures of merit of a similarity matrix, with VPR-Bench's definitions:
//! `read_ground_truth`, `recall_at_n`, `pr_auc`, `recall_at_100p`, `evaluate`, `pair_labels`.

use std::collections::BTreeMap;
use std::path::PathBuf;

use numpy::{IntoPyArray, PyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use vpr_data::GroundTruth;
use vpr_eval::metrics::{Metrics, evaluate as evaluate_matrix};

use crate::arrays;
use crate::error::Error;

/// Per query, the indices of its correct references, as int64 arrays (empty for a query without
/// a match).
pub fn rows<'py>(py: Python<'py>, gt: &GroundTruth) -> Vec<Bound<'py, PyArray1<i64>>> {
    (0..gt.n_queries())
        .map(|q| {
            let row: Vec<i64> = gt.correct(q).iter().map(|&r| r as i64).collect();
            row.into_pyarray(py)
        })
        .collect()
}

/// The ground truth in `path`: VPR-Bench's pickled `ground_truth_new.npy` or the CSV (`query,
/// ref` rows), as per query the indices of its correct references.
#[pyfunction]
pub fn read_ground_truth(py: Python<'_>, path: PathBuf) -> PyResult<Vec<Bound<'_, PyArray1<i64>>>> {
    let gt = GroundTruth::read(&path).map_err(Error::from)?;
    Ok(rows(py, &gt))
}

/// [`evaluate_matrix`] of a Python similarity matrix and ground truth, without the GIL.
fn metrics(
    py: Python<'_>,
    similarity: &Bound<'_, PyAny>,
    gt: &Bound<'_, PyAny>,
    soft: Option<&Bound<'_, PyAny>>,
    ns: &[usize],
) -> PyResult<Metrics> {
    let s = arrays::matrix(similarity, "similarity")?;
    let gt = arrays::ground_truth(gt, "ground truth")?;
    let soft = soft
        .map(|s| arrays::ground_truth(s, "soft ground truth"))
        .transpose()?;
    let view = s.as_array();
    Ok(py
        .detach(|| evaluate_matrix(view, &gt, soft.as_ref(), ns))
        .map_err(Error::from)?)
}

/// Recall@N of `similarity` `(Q, R)` against `ground_truth` (a file, or per query its correct
/// references) for each N of `ns`: `{N: recall}`. Ties go to the lower reference index; a query
/// without a match counts as a failure (VPR-Bench).
#[pyfunction]
#[pyo3(signature = (similarity, ground_truth, ns = vec![1, 5, 10]))]
pub fn recall_at_n(
    py: Python<'_>,
    similarity: &Bound<'_, PyAny>,
    ground_truth: &Bound<'_, PyAny>,
    ns: Vec<usize>,
) -> PyResult<BTreeMap<usize, f64>> {
    let m = metrics(py, similarity, ground_truth, None, &ns)?;
    Ok(m.recall.into_iter().collect())
}

/// VPR-Bench's area under the precision–recall curve of the top-1 retrievals; `None` when no
/// top-1 retrieval is correct.
#[pyfunction]
pub fn pr_auc(
    py: Python<'_>,
    similarity: &Bound<'_, PyAny>,
    ground_truth: &Bound<'_, PyAny>,
) -> PyResult<Option<f64>> {
    let m = metrics(py, similarity, ground_truth, None, &[1])?;
    Ok(m.pr.map(|p| p.auc))
}

/// VPR-Bench's recall at 100 % precision of the top-1 retrievals; `None` when no top-1
/// retrieval is correct.
#[pyfunction]
pub fn recall_at_100p(
    py: Python<'_>,
    similarity: &Bound<'_, PyAny>,
    ground_truth: &Bound<'_, PyAny>,
) -> PyResult<Option<f64>> {
    let m = metrics(py, similarity, ground_truth, None, &[1])?;
    Ok(m.pr.map(|p| p.recall_at_full_precision))
}

/// Every figure `vpr recall --json` prints, as that dict: `recall@N` for each of `ns` (as
/// `--n`, by default 1, 5, 10), `pr_auc`, `recall@100p`, `extended_precision` and the counts. `soft` (VPR_Tutorial's
/// `GTsoft`) leaves each query's soft-only references out of its ranking.
#[pyfunction]
#[pyo3(signature = (similarity, ground_truth, ns = vec![1, 5, 10], soft = None))]
pub fn evaluate<'py>(
    py: Python<'py>,
    similarity: &Bound<'py, PyAny>,
    ground_truth: &Bound<'_, PyAny>,
    ns: Vec<usize>,
    soft: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let m = metrics(py, similarity, ground_truth, soft, &ns)?;
    Ok(pythonize::pythonize(py, &m).map_err(|e| Error::value(e.to_string()))?)
}

/// The paper's labels of one dataset: `pairs` `(Q, C)` uint8, 1 where MPF of `base` and
/// candidate c localises the query; `alone` `(Q, 1 + C)`, each technique by itself, the base
/// first; `all_fused` `(Q,)`, MPF of all.
#[pyfunction]
pub fn pair_labels<'py>(
    py: Python<'py>,
    base: &Bound<'py, PyAny>,
    candidates: Vec<Bound<'py, PyAny>>,
    ground_truth: &Bound<'_, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let base = arrays::matrix(base, "base")?;
    let candidates = arrays::matrices(&candidates, "candidate")?;
    let gt = arrays::ground_truth(ground_truth, "ground truth")?;
    let base_view = base.as_array();
    let views = arrays::views(&candidates);
    let names: Vec<String> = (0..views.len()).map(|c| format!("candidate {c}")).collect();
    let labels = py
        .detach(|| {
            let named: Vec<(&str, _)> = names.iter().map(String::as_str).zip(views).collect();
            vpr_labels::label(("base", base_view), &named, &gt)
        })
        .map_err(Error::from)?;
    let out = PyDict::new(py);
    out.set_item("pairs", labels.pairs.into_pyarray(py))?;
    out.set_item("alone", labels.alone.into_pyarray(py))?;
    out.set_item("all_fused", labels.all_fused.into_pyarray(py))?;
    Ok(out)
}
