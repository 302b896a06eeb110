//! Multi-process fusion of similarity matrices: `mpf` and `mpf_top_k`.

use ndarray::Array2;
use numpy::{IntoPyArray, PyArray2};
use pyo3::prelude::*;

use crate::arrays;
use crate::error::{Error, Result};

/// The multi-process fusion of `matrices` (each `(Q, R)` float32, not copied): every query's row
/// min–max normalised per matrix, then summed. Shapes must agree and scores be finite.
#[pyfunction]
#[pyo3(signature = (*matrices))]
pub fn mpf<'py>(
    py: Python<'py>,
    matrices: Vec<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let arrays = arrays::matrices(&matrices, "matrix")?;
    let views = arrays::views(&arrays);
    let fused = py
        .detach(|| vpr_fusion::fuse(&views))
        .map_err(Error::from)?;
    Ok(fused.into_pyarray(py))
}

/// Indices and scores of the best references, `(Q, k)` each.
type Ranked<'py> = (Bound<'py, PyArray2<i64>>, Bound<'py, PyArray2<f32>>);

/// The `k` best references of every query under [`mpf`] of `matrices`, best first, ties to the
/// lower index: `(indices, scores)`, `(Q, min(k, R))` int64 and float32.
#[pyfunction]
#[pyo3(signature = (*matrices, k))]
pub fn mpf_top_k<'py>(
    py: Python<'py>,
    matrices: Vec<Bound<'py, PyAny>>,
    k: i64,
) -> PyResult<Ranked<'py>> {
    let k = usize::try_from(k)
        .ok()
        .filter(|&k| k > 0)
        .ok_or_else(|| Error::value(format!("k: {k}: at least one reference per query")))?;
    let arrays = arrays::matrices(&matrices, "matrix")?;
    let mut views = arrays::views(&arrays);
    let (indices, scores) = py.detach(|| top_k(&mut views, k))?;
    Ok((indices.into_pyarray(py), scores.into_pyarray(py)))
}

/// [`vpr_fusion::fuse_top_k`] of `views` as two arrays.
fn top_k(
    views: &mut [ndarray::ArrayView2<'_, f32>],
    k: usize,
) -> Result<(Array2<i64>, Array2<f32>)> {
    // Blocks of queries bound the fused rows held at once, as `vpr fuse --top-k` streams them.
    const BLOCK_ROWS: usize = 256;
    let top = vpr_fusion::fuse_top_k(views, BLOCK_ROWS, k)?;
    let width = top.rows.first().map_or(0, Vec::len);
    let mut indices = Array2::<i64>::zeros((top.rows.len(), width));
    let mut scores = Array2::<f32>::zeros((top.rows.len(), width));
    for (q, row) in top.rows.iter().enumerate() {
        for (j, &(r, s)) in row.iter().enumerate() {
            indices[[q, j]] = r as i64;
            scores[[q, j]] = s;
        }
    }
    Ok((indices, scores))
}
