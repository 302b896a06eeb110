//! VPR-Bench's stored technique outputs, `precomputed_data_corrected.npy`.
//!
//! The file is a pickled numpy object array of six items: query indices, the retrieved
//! reference of each query, its score, the full query×reference similarity matrix, the
//! encoding seconds per image and the matching seconds per pair. The arrays inside are float32,
//! float64 or int64, pickled by Python 2.

use std::path::Path;

use ndarray::Array2;
use serde_pickle::Value;

use crate::npy::{DType, NpyFile, check_finite};
use crate::pickle::{self, Holds, PickledData};
use crate::{DataError, Result};

/// One technique's outputs on one dataset, as VPR-Bench stored them.
#[derive(Debug, Clone)]
pub struct Precomputed {
    /// Index of each query (VPR-Bench stores 0..Q).
    pub query_indices: Vec<i64>,
    /// The reference each query retrieved.
    pub retrieved: Vec<i64>,
    /// The score of that reference.
    pub best_scores: Vec<f32>,
    /// The full query×reference similarity matrix, higher = more similar.
    pub similarity: Array2<f32>,
    /// Seconds to encode one image.
    pub encode_seconds: f64,
    /// Seconds to match one query–reference pair.
    pub match_seconds: f64,
}

/// Reads a `precomputed_data_corrected.npy` file.
pub fn read_precomputed(path: &Path) -> Result<Precomputed> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    precomputed_from_bytes(path, bytes)
}

/// [`read_precomputed`] on the file's bytes; `path` names the file in errors.
pub fn precomputed_from_bytes(path: &Path, bytes: Vec<u8>) -> Result<Precomputed> {
    let file = NpyFile::parse(path, bytes)?;
    let expected = "VPR-Bench precomputed matches (an object array of 6 items)";
    let unexpected = |found: String| DataError::UnexpectedContent {
        path: path.to_owned(),
        expected,
        found,
    };
    if file.dtype != DType::Object {
        return Err(unexpected(format!(
            "a numeric array of dtype {}",
            file.descr
        )));
    }
    let value = pickle::decode(path, &file.bytes[file.data_offset..])?;
    let outer = pickle::as_array(&value).ok_or_else(|| unexpected(pickle::describe(&value)))?;
    let PickledData::Objects(items) = &outer.data else {
        return Err(unexpected("a numeric array".into()));
    };
    if items.len() != 6 {
        return Err(unexpected(format!(
            "an object array of {} items",
            items.len()
        )));
    }
    let array = |i: usize, what: &'static str, holds: Holds| -> Result<(Vec<usize>, Vec<f64>)> {
        let a = pickle::as_array(&items[i]).ok_or_else(|| DataError::UnexpectedContent {
            path: path.to_owned(),
            expected: what,
            found: format!("item {i} is {}", pickle::describe(&items[i])),
        })?;
        Ok((a.shape.clone(), a.to_f64(path, holds)?))
    };
    let seconds = |i: usize| match &items[i] {
        Value::F64(v) => Ok(*v),
        Value::I64(v) => Ok(*v as f64),
        other => Err(unexpected(format!(
            "item {i} is {}",
            pickle::describe(other)
        ))),
    };
    let (_, query_indices) = array(0, "query indices (item 0)", Holds::Indices)?;
    let (_, retrieved) = array(1, "retrieved references (item 1)", Holds::Indices)?;
    let (_, best_scores) = array(2, "best scores (item 2)", Holds::Scores)?;
    let (shape, matrix) = array(3, "a similarity matrix (item 3)", Holds::Scores)?;
    let [rows, cols] = shape[..] else {
        return Err(DataError::Shape {
            path: path.to_owned(),
            found: shape,
            expected: "a 2-D similarity matrix in item 3".into(),
        });
    };
    if query_indices.len() != rows || retrieved.len() != rows || best_scores.len() != rows {
        return Err(unexpected(format!(
            "{} query indices, {} retrieved and {} scores for a {rows}x{cols} matrix",
            query_indices.len(),
            retrieved.len(),
            best_scores.len()
        )));
    }
    let similarity =
        Array2::from_shape_vec((rows, cols), matrix.into_iter().map(|v| v as f32).collect())
            .map_err(|e| unexpected(e.to_string()))?;
    check_finite(path, &similarity)?;
    Ok(Precomputed {
        query_indices: query_indices.into_iter().map(|v| v as i64).collect(),
        retrieved: retrieved.into_iter().map(|v| v as i64).collect(),
        best_scores: best_scores.into_iter().map(|v| v as f32).collect(),
        similarity,
        encode_seconds: seconds(4)?,
        match_seconds: seconds(5)?,
    })
}
