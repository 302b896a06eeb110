//! VPR_Tutorial's ground truth: the boolean matrices `GThard` and `GTsoft` (references ×
//! queries) of a numpy `.npz` archive, as `datasets/load_dataset.py` of stschubert/VPR_Tutorial
//! loads them.
//!
//! The archive is opened with the `zip` crate and each member's `.npy` header read by this
//! crate's checked reader, rather than by `ndarray-npy`'s `NpzReader`: that one allocates what a
//! member's header claims, and a bool matrix compresses so well that a small hostile file could
//! claim gigabytes. Here the caller says which shape the matrix must have (that of the
//! similarity matrix it scores), the header is checked against it before any data is read, and
//! the read is bounded by it.

use std::io::Read;
use std::path::{Path, PathBuf};

use crate::ground_truth::GroundTruth;
use crate::npy::{DType, read_checked_header};
use crate::{DataError, Result};

/// Hard and, where the archive has it, soft ground truth of one dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HardSoft {
    /// The references each query must match (`GThard`).
    pub hard: GroundTruth,
    /// The references each query may match without penalty (`GTsoft`), if given.
    pub soft: Option<GroundTruth>,
}

/// Reads `GThard` and, if present, `GTsoft` from a VPR_Tutorial `.npz` archive (stored or
/// deflated), both of which must be `n_refs` × `n_queries` (references × queries, as
/// VPR_Tutorial's matrices are). Any numeric or bool dtype is accepted, non-zero meaning a
/// match, as VPR_Tutorial's `.astype('bool')` reads them.
pub fn read_hard_soft(path: &Path, n_refs: usize, n_queries: usize) -> Result<HardSoft> {
    let mut archive = open(path)?;
    let hard = read_member(&mut archive, path, "GThard", n_refs, n_queries)?
        .ok_or_else(|| missing(&archive, path, "GThard"))?;
    let soft = read_member(&mut archive, path, "GTsoft", n_refs, n_queries)?;
    Ok(HardSoft { hard, soft })
}

/// Reads `GTsoft` alone from a VPR_Tutorial `.npz` archive, `n_refs` × `n_queries`.
pub fn read_soft(path: &Path, n_refs: usize, n_queries: usize) -> Result<GroundTruth> {
    let mut archive = open(path)?;
    read_member(&mut archive, path, "GTsoft", n_refs, n_queries)?
        .ok_or_else(|| missing(&archive, path, "GTsoft"))
}

/// Opens the archive, naming it in errors.
fn open(path: &Path) -> Result<zip::ZipArchive<std::fs::File>> {
    let file = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    zip::ZipArchive::new(file).map_err(|e| DataError::Npz {
        path: path.to_owned(),
        reason: e.to_string(),
    })
}

/// The error for an archive without the member `name`, listing what it holds.
fn missing<R: std::io::Read + std::io::Seek>(
    archive: &zip::ZipArchive<R>,
    path: &Path,
    name: &str,
) -> DataError {
    DataError::Npz {
        path: path.to_owned(),
        reason: format!(
            "no {name} array (members: {})",
            archive.file_names().collect::<Vec<_>>().join(", ")
        ),
    }
}

/// One member `NAME.npy` as ground truth, `None` when the archive has no such member.
fn read_member<R: std::io::Read + std::io::Seek>(
    archive: &mut zip::ZipArchive<R>,
    path: &Path,
    name: &str,
    n_refs: usize,
    n_queries: usize,
) -> Result<Option<GroundTruth>> {
    let member_path = PathBuf::from(format!("{}:{name}", path.display()));
    let npz_err = |reason: String| DataError::Npz {
        path: member_path.clone(),
        reason,
    };
    let mut entry = match archive.by_name(&format!("{name}.npy")) {
        Ok(entry) => entry,
        Err(zip::result::ZipError::FileNotFound) => return Ok(None),
        Err(e) => return Err(npz_err(e.to_string())),
    };
    let (dtype, descr, shape) = read_checked_header(&member_path, &mut entry)?;
    if dtype == DType::Object {
        return Err(DataError::DType {
            path: member_path,
            found: descr,
            expected: "bool or a numeric dtype",
        });
    }
    if shape != [n_refs, n_queries] {
        return Err(DataError::Shape {
            path: member_path,
            found: shape,
            expected: format!(
                "{n_refs} references × {n_queries} queries, the similarity matrix's (transposed)"
            ),
        });
    }
    // The shape is the similarity matrix's, so this is bounded by what is already in memory.
    let size = dtype.size();
    let want = n_refs * n_queries * size;
    let mut data = Vec::with_capacity(want);
    (&mut entry)
        .take(want as u64 + 1)
        .read_to_end(&mut data)
        .map_err(|e| npz_err(e.to_string()))?;
    if data.len() != want {
        return Err(npz_err(format!(
            "holds {} data bytes for shape [{n_refs}, {n_queries}], expected {want}",
            data.len()
        )));
    }
    // Non-zero is a match, as numpy's `astype(bool)`: floats by value (so -0.0 is not one),
    // integers and bools by their bytes. C order puts reference r, query q at r * n_queries + q.
    let is_match = |e: &[u8]| match dtype {
        DType::F32 => f32::from_le_bytes([e[0], e[1], e[2], e[3]]) != 0.0,
        DType::F64 => f64::from_le_bytes(std::array::from_fn(|i| e[i])) != 0.0,
        _ => e.iter().any(|&b| b != 0),
    };
    let mut rows = vec![Vec::new(); n_queries];
    for (i, element) in data.chunks_exact(size).enumerate() {
        if is_match(element) {
            rows[i % n_queries].push(i / n_queries);
        }
    }
    Ok(Some(GroundTruth::from_rows(member_path, rows)))
}
