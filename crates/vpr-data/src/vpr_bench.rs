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

/// Where VPR-Bench keeps the stored outputs of technique folder `folder` on dataset folder
/// `dataset`, under VPR-Bench's files `vpr_bench_dir` (`precomputed_matches/` as it ships).
pub fn precomputed_path(
    vpr_bench_dir: &std::path::Path,
    dataset: &str,
    folder: &str,
) -> std::path::PathBuf {
    vpr_bench_dir
        .join("precomputed_matches")
        .join(dataset)
        .join(folder)
        .join("precomputed_data_corrected.npy")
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
    let items = Items {
        query_indices: &query_indices,
        retrieved: &retrieved,
        best_scores: &best_scores,
        similarity: &similarity,
    };
    let (encode_seconds, match_seconds) = (seconds(4)?, seconds(5)?);
    items
        .check(encode_seconds, match_seconds)
        .map_err(|reason| DataError::Inconsistent {
            path: path.to_owned(),
            reason,
        })?;
    Ok(Precomputed {
        query_indices: query_indices.into_iter().map(|v| v as i64).collect(),
        retrieved: retrieved.into_iter().map(|v| v as i64).collect(),
        best_scores: best_scores.into_iter().map(|v| v as f32).collect(),
        similarity,
        encode_seconds,
        match_seconds,
    })
}

/// The per-query items of a precomputed file, as read.
struct Items<'a> {
    query_indices: &'a [f64],
    retrieved: &'a [f64],
    best_scores: &'a [f64],
    similarity: &'a Array2<f32>,
}

impl Items<'_> {
    /// Checks the items against each other, as VPR-Bench writes them: query `i` has index `i`,
    /// its retrieved reference is a column of the matrix holding the row's highest score, and
    /// its best score is that entry (to float32 rounding); the timings are finite and not
    /// negative. Every file VPR-Bench ships holds these exactly.
    fn check(&self, encode_seconds: f64, match_seconds: f64) -> std::result::Result<(), String> {
        let cols = self.similarity.ncols();
        for (query, row) in self.similarity.outer_iter().enumerate() {
            let index = self.query_indices[query];
            if index != query as f64 {
                return Err(format!(
                    "item 0 gives query {query} the index {index}, not {query}"
                ));
            }
            let retrieved = self.retrieved[query];
            if retrieved.fract() != 0.0 || !(0.0..cols as f64).contains(&retrieved) {
                return Err(format!(
                    "item 1 retrieves reference {retrieved} for query {query}, but the matrix \
                     (item 3) has {cols} references"
                ));
            }
            let entry = row[retrieved as usize];
            let best = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            if entry < best {
                return Err(format!(
                    "item 1 retrieves reference {retrieved} for query {query}, scored {entry} in \
                     the matrix (item 3), whose row peaks at {best}"
                ));
            }
            let score = self.best_scores[query];
            if score as f32 != entry {
                return Err(format!(
                    "item 2 scores query {query}'s retrieval {score}, but the matrix (item 3) \
                     holds {entry}"
                ));
            }
        }
        for (item, seconds) in [(4, encode_seconds), (5, match_seconds)] {
            if !(seconds.is_finite() && seconds >= 0.0) {
                return Err(format!("item {item} gives {seconds} seconds"));
            }
        }
        Ok(())
    }
}
