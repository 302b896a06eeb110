//! VPR_Tutorial's ground truth: the boolean matrices `GThard` and `GTsoft` (references ×
//! queries) of a numpy `.npz` archive, as `datasets/load_dataset.py` of stschubert/VPR_Tutorial
//! loads them.
//!
//! The archive is opened with the `zip` crate and each member parsed by this crate's checked
//! `.npy` reader, rather than by `ndarray-npy`'s `NpzReader`: that one allocates what a member's
//! header claims before reading it, and a bool matrix compresses so well that a small hostile
//! file could claim gigabytes. Here a member's declared size is checked against
//! [`MAX_MEMBER_BYTES`] first and the read is bounded by it.

use std::io::Read;
use std::path::{Path, PathBuf};

use crate::ground_truth::GroundTruth;
use crate::npy::{DType, NpyFile};
use crate::{DataError, Result};

/// The largest uncompressed member read, 4 GiB: a 65,536 × 65,536 bool matrix.
pub const MAX_MEMBER_BYTES: u64 = 1 << 32;

/// Hard and, where the archive has it, soft ground truth of one dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HardSoft {
    /// The references each query must match (`GThard`).
    pub hard: GroundTruth,
    /// The references each query may match without penalty (`GTsoft`), if given.
    pub soft: Option<GroundTruth>,
    /// References (rows of the matrices).
    pub n_refs: usize,
}

/// Reads `GThard` and, if present, `GTsoft` from a VPR_Tutorial `.npz` archive (stored or
/// deflated). Both are references × queries and of the same shape; any numeric or bool dtype
/// is accepted, non-zero meaning a match, as VPR_Tutorial's `.astype('bool')` reads them.
pub fn read_hard_soft(path: &Path) -> Result<HardSoft> {
    let file = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let mut archive = zip::ZipArchive::new(file).map_err(|e| DataError::Npz {
        path: path.to_owned(),
        reason: e.to_string(),
    })?;
    let hard = read_member(&mut archive, path, "GThard")?.ok_or_else(|| DataError::Npz {
        path: path.to_owned(),
        reason: format!(
            "no GThard array (members: {})",
            archive.file_names().collect::<Vec<_>>().join(", ")
        ),
    })?;
    let soft = read_member(&mut archive, path, "GTsoft")?;
    if let Some(soft) = &soft
        && soft.1 != hard.1
    {
        return Err(DataError::Npz {
            path: path.to_owned(),
            reason: format!("GTsoft has shape {:?} but GThard {:?}", soft.1, hard.1),
        });
    }
    let n_refs = hard.1[0];
    Ok(HardSoft {
        hard: hard.0,
        soft: soft.map(|s| s.0),
        n_refs,
    })
}

/// One member `NAME.npy` as ground truth with its shape, `None` when the archive has no such
/// member.
fn read_member<R: std::io::Read + std::io::Seek>(
    archive: &mut zip::ZipArchive<R>,
    path: &Path,
    name: &str,
) -> Result<Option<(GroundTruth, [usize; 2])>> {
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
    let size = entry.size();
    if size > MAX_MEMBER_BYTES {
        return Err(npz_err(format!(
            "member claims {size} bytes, more than the {MAX_MEMBER_BYTES} read"
        )));
    }
    let mut bytes = Vec::with_capacity(size as usize);
    (&mut entry)
        .take(size)
        .read_to_end(&mut bytes)
        .map_err(|e| npz_err(e.to_string()))?;
    drop(entry);
    let npy = NpyFile::parse(&member_path, bytes)?;
    let &[n_refs, n_queries] = npy.shape.as_slice() else {
        return Err(DataError::Shape {
            path: member_path,
            found: npy.shape,
            expected: "two dimensions, references × queries".into(),
        });
    };
    let data = &npy.bytes[npy.data_offset..];
    let size = npy.dtype.size();
    if npy.dtype == DType::Object {
        return Err(DataError::DType {
            path: member_path,
            found: npy.descr,
            expected: "bool or a numeric dtype",
        });
    }
    // Non-zero is a match, as numpy's `astype(bool)`: floats by value (so -0.0 is not one),
    // integers and bools by their bytes. C order puts reference r, query q at r * n_queries + q.
    let is_match = |e: &[u8]| match npy.dtype {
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
    Ok(Some((
        GroundTruth::from_rows(member_path, rows),
        [n_refs, n_queries],
    )))
}
