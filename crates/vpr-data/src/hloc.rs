//! hloc's files (cvg/Hierarchical-Localization): retrieval pairs as `pairs-*.txt` and, behind
//! the `hdf5` feature, global descriptors as the `global-feats-*.h5` files of its
//! `extract_features.py`.
//!
//! hloc names images by their path relative to its image folder, with `/` separators; a
//! dataset here is named relative to its root (`query/0000001.png`, `ref/0000001.png`), so a
//! dataset folder handed to hloc as its `image_dir` gives the same names. A pairs file has one
//! `QUERY_NAME REF_NAME` line per pair, as `pairs_from_retrieval.py` writes it (lines joined by
//! a newline, none after the last). A features file holds, for each image name, a group at that
//! path (nested, one per `/`) with a dataset `global_descriptor` of shape (D,), float32 or
//! float16 (hloc's `--as_half`).
//!
//! # Example
//!
//! ```
//! use vpr_data::hloc::{read_pairs, write_pairs};
//!
//! # fn main() -> Result<(), vpr_data::DataError> {
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("pairs-netvlad.txt");
//! write_pairs(&path, [("query/0.png", "ref/3.png"), ("query/0.png", "ref/4.png")])?;
//! assert_eq!(std::fs::read_to_string(&path).unwrap(), "query/0.png ref/3.png\nquery/0.png ref/4.png");
//! assert_eq!(read_pairs(&path)?.len(), 2);
//! # Ok(())
//! # }
//! ```

use std::path::{Path, PathBuf};

use crate::atomic::write_atomic;
use crate::{DataError, Dataset, Result};

/// The names hloc gives a dataset's images when the dataset's folder is its image folder:
/// each path relative to the root, `/`-separated, queries then references.
pub fn image_names(ds: &Dataset) -> Result<(Vec<String>, Vec<String>)> {
    let name = |path: &PathBuf| -> Result<String> {
        let rel = path.strip_prefix(ds.root()).unwrap_or(path);
        let parts: Option<Vec<&str>> = rel.components().map(|c| c.as_os_str().to_str()).collect();
        parts
            .map(|p| p.join("/"))
            .ok_or_else(|| DataError::BadName {
                path: path.clone(),
                reason: "is not valid UTF-8".into(),
            })
    };
    Ok((
        ds.queries().iter().map(name).collect::<Result<_>>()?,
        ds.refs().iter().map(name).collect::<Result<_>>()?,
    ))
}

/// Writes a pairs file atomically, one `QUERY REF` line per pair, as hloc writes it. A name
/// holding white space is refused: the format separates the two names by it.
pub fn write_pairs<'a>(
    path: &Path,
    pairs: impl IntoIterator<Item = (&'a str, &'a str)>,
) -> Result<()> {
    let mut lines = Vec::new();
    for (q, r) in pairs {
        if let Some(bad) = [q, r]
            .into_iter()
            .find(|n| n.chars().any(char::is_whitespace))
        {
            return Err(DataError::BadName {
                path: path.to_owned(),
                reason: format!("`{bad}` contains white space, which a pairs file cannot hold"),
            });
        }
        lines.push(format!("{q} {r}"));
    }
    let text = lines.join("\n");
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

/// Reads a pairs file: one pair of names per non-empty line, separated by white space.
pub fn read_pairs(path: &Path) -> Result<Vec<(String, String)>> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(
            |(i, line)| match line.split_whitespace().collect::<Vec<_>>()[..] {
                [q, r] => Ok((q.to_owned(), r.to_owned())),
                _ => Err(DataError::Parse {
                    path: path.to_owned(),
                    line: i + 1,
                    reason: format!("expected `QUERY REF`, found `{line}`"),
                }),
            },
        )
        .collect()
}

#[cfg(feature = "hdf5")]
pub use features::{GlobalFeatures, read_global_features, write_global_features};

#[cfg(feature = "hdf5")]
mod features {
    //! hloc's global-features HDF5 files, through the `hdf5` crate (hdf5-metno) and the system's
    //! libhdf5.

    use std::path::Path;

    use hdf5::{File, Group, LinkType, LocationType};
    use ndarray::{Array2, ArrayView2};

    use crate::{DataError, Result};

    /// The dataset name hloc stores a global descriptor under.
    const KEY: &str = "global_descriptor";

    /// How much more data a file may claim than it has bytes: HDF5 datasets may be compressed,
    /// but a declared shape with no data behind it (a fill value) must not make the reader
    /// allocate without bound.
    const MAX_EXPANSION: u64 = 16;

    /// Global descriptors by image name, in the file's order of names (sorted).
    #[derive(Debug, Clone, PartialEq)]
    pub struct GlobalFeatures {
        /// Image names (`/`-separated paths).
        pub names: Vec<String>,
        /// One row per name.
        pub descriptors: Array2<f32>,
    }

    impl GlobalFeatures {
        /// The rows of `names`, in that order; errors name the file and the first name it lacks.
        pub fn rows_of(&self, path: &Path, names: &[String]) -> Result<Array2<f32>> {
            let mut out = Array2::zeros((names.len(), self.descriptors.ncols()));
            for (i, name) in names.iter().enumerate() {
                let row = self
                    .names
                    .binary_search(name)
                    .map_err(|_| DataError::Hdf5 {
                        path: path.to_owned(),
                        reason: format!(
                            "no global descriptor for image {name} ({} names, e.g. {})",
                            self.names.len(),
                            self.names.first().map_or("none", String::as_str)
                        ),
                    })?;
                out.row_mut(i).assign(&self.descriptors.row(row));
            }
            Ok(out)
        }
    }

    fn h5_err(path: &Path) -> impl Fn(hdf5::Error) -> DataError + '_ {
        move |e| DataError::Hdf5 {
            path: path.to_owned(),
            reason: e.to_string(),
        }
    }

    /// Reads every `global_descriptor` of an hloc features file as f32 (float16 is widened),
    /// names sorted. Errors when descriptors differ in length, are not 1-D, or claim more data
    /// than the file can hold.
    pub fn read_global_features(path: &Path) -> Result<GlobalFeatures> {
        let size = std::fs::metadata(path)
            .map_err(|e| DataError::io(path, e))?
            .len();
        let file = File::open(path).map_err(h5_err(path))?;
        let mut names = Vec::new();
        walk(&file, "", &mut names, 0).map_err(h5_err(path))?;
        names.sort();
        let err = |reason: String| DataError::Hdf5 {
            path: path.to_owned(),
            reason,
        };
        let Some(first) = names.first() else {
            return Err(err(format!("no group holds a {KEY} dataset")));
        };
        let dim = descriptor_shape(&file, first).map_err(h5_err(path))?;
        let claimed = (names.len() as u64).saturating_mul(dim as u64 * 4);
        if claimed > size.saturating_mul(MAX_EXPANSION) + (1 << 20) {
            return Err(err(format!(
                "{} descriptors of {dim} values claim {claimed} bytes, more than {MAX_EXPANSION} times the file's {size}",
                names.len()
            )));
        }
        let mut descriptors = Array2::zeros((names.len(), dim));
        for (i, name) in names.iter().enumerate() {
            let ds = file
                .dataset(&format!("{name}/{KEY}"))
                .map_err(h5_err(path))?;
            if ds.shape() != [dim] {
                return Err(err(format!(
                    "{name}/{KEY} has shape {:?}, but {first}/{KEY} has [{dim}]",
                    ds.shape()
                )));
            }
            let values: Vec<f32> = ds.read_raw::<f32>().map_err(h5_err(path))?;
            descriptors
                .row_mut(i)
                .assign(&ndarray::ArrayView1::from(&values));
        }
        Ok(GlobalFeatures { names, descriptors })
    }

    /// The length of `name`'s descriptor, which must be 1-D.
    fn descriptor_shape(file: &File, name: &str) -> hdf5::Result<usize> {
        let ds = file.dataset(&format!("{name}/{KEY}"))?;
        match ds.shape()[..] {
            [d] => Ok(d),
            ref other => Err(format!("{name}/{KEY} has shape {other:?}, expected (D,)").into()),
        }
    }

    /// How deep groups may nest: hloc's names are paths of a few folders.
    const MAX_DEPTH: usize = 64;

    /// Collects the names of the groups under `group` that hold a `global_descriptor`, as
    /// hloc's `list_h5_names` does (the parent of each dataset). Only hard links are followed
    /// (a soft or external link could point anywhere, another file included), and a group
    /// linked from more than one place is refused: hloc writes each group once, and a group
    /// that links back to its parent would otherwise be walked for ever.
    fn walk(group: &Group, prefix: &str, out: &mut Vec<String>, depth: usize) -> hdf5::Result<()> {
        if depth > MAX_DEPTH {
            return Err(format!("{prefix}: groups nest deeper than {MAX_DEPTH} levels").into());
        }
        let mut members = Vec::new();
        group.iter_visit_default(|name, info| {
            if info.link_type == LinkType::Hard {
                members.push(name.to_owned());
            }
            Ok(())
        })?;
        for member in members {
            let full = if prefix.is_empty() {
                member.clone()
            } else {
                format!("{prefix}/{member}")
            };
            let info = group.loc_info_by_name(&member)?;
            match info.loc_type {
                LocationType::Group if info.num_links > 1 => {
                    return Err(format!(
                        "group {full} is linked from {} places; hloc writes each group once",
                        info.num_links
                    )
                    .into());
                }
                LocationType::Group => walk(&group.group(&member)?, &full, out, depth + 1)?,
                LocationType::Dataset if member == KEY && !prefix.is_empty() => {
                    out.push(prefix.to_owned());
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// Writes `descriptors` (one row per name) as an hloc global-features file, float16 when
    /// `half` (hloc's `--as_half`). The file is built in a private temporary folder and then
    /// written into place atomically: libhdf5 locks the files it writes itself, so it cannot
    /// write the locked temp file [`crate::atomic::write_atomic`] renames.
    pub fn write_global_features(
        path: &Path,
        names: &[String],
        descriptors: ArrayView2<'_, f32>,
        half: bool,
    ) -> Result<()> {
        if names.len() != descriptors.nrows() {
            return Err(DataError::Hdf5 {
                path: path.to_owned(),
                reason: format!(
                    "{} names for {} descriptors",
                    names.len(),
                    descriptors.nrows()
                ),
            });
        }
        let dir = tempfile::tempdir().map_err(|e| DataError::io(path, e))?;
        let tmp = dir.path().join("features.h5");
        {
            let file = File::with_options()
                .with_fapl(|p| p.libver_latest())
                .create(&tmp)
                .map_err(h5_err(path))?;
            for (name, row) in names.iter().zip(descriptors.rows()) {
                let group = file.create_group(name).map_err(h5_err(path))?;
                let values = row.to_vec();
                let builder = group.new_dataset_builder();
                if half {
                    builder
                        .with_data_as(
                            &values[..],
                            &hdf5::types::TypeDescriptor::Float(hdf5::types::FloatSize::U2),
                        )
                        .create(KEY)
                } else {
                    builder.with_data(&values[..]).create(KEY)
                }
                .map_err(h5_err(path))?;
            }
        }
        let bytes = std::fs::read(&tmp).map_err(|e| DataError::io(&tmp, e))?;
        crate::atomic::write_atomic(path, |w| w.write_all(&bytes))
    }
}
