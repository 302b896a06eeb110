//! The approximate backend: usearch's HNSW graph (the `usearch` crate), its vectors stored as
//! f32, f16 or i8, saved to one file with a record beside it, and opened either loaded into
//! memory or memory-mapped with usearch's `view()` (pages read as searches touch them).
//!
//! The record (`FILE.json`) holds the technique's fingerprint, the parameters and the file's
//! length; [`UsearchIndex::open`] refuses a file whose length or header disagrees with it.
//! Beyond that an index file is trusted, as a database's files are: hashing gigabytes at every
//! open would cost what memory-mapping saves, and usearch's loader reads what the header
//! claims (a mapped file truncated while in use faults the process).

use std::path::Path;

use ndarray::ArrayView2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use usearch::{Index, IndexOptions, MetricKind, ScalarKind};

use crate::{Hit, IndexError, Metric, RefIndex, check_dim, sort_hits};
pub use crate::{Quantization, record_path};

/// Unchecked HNSW parameters (0 lets usearch choose).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UsearchParams {
    /// How descriptors are compared.
    pub metric: Metric,
    /// How vectors are stored.
    pub quantization: Quantization,
    /// Edges per node (usearch's default 16).
    pub connectivity: usize,
    /// Candidates kept while inserting (default 128).
    pub expansion_add: usize,
    /// Candidates kept while searching (default 64); raise it for recall.
    pub expansion_search: usize,
}

impl Default for UsearchParams {
    fn default() -> Self {
        UsearchParams {
            metric: Metric::Cosine,
            quantization: Quantization::F32,
            connectivity: 0,
            expansion_add: 0,
            expansion_search: 0,
        }
    }
}

impl UsearchParams {
    /// usearch's options for descriptors of `dim` values, refusing what usearch would get wrong
    /// silently (an i8 dot product: usearch's i8 assumes unit vectors).
    fn options(&self, dim: usize) -> Result<IndexOptions, IndexError> {
        if dim == 0 {
            return Err(IndexError::Params {
                reason: "descriptors of no values".into(),
            });
        }
        let metric = match (self.metric, self.quantization) {
            (Metric::Cosine, _) => MetricKind::Cos,
            (Metric::Dot, Quantization::I8) => {
                return Err(IndexError::Params {
                    reason: "i8 storage keeps directions only: use metric cosine (equal to dot for unit descriptors)".into(),
                });
            }
            (Metric::Dot, _) => MetricKind::IP,
        };
        Ok(IndexOptions {
            dimensions: dim,
            metric,
            quantization: match self.quantization {
                Quantization::F32 => ScalarKind::F32,
                Quantization::F16 => ScalarKind::F16,
                Quantization::I8 => ScalarKind::I8,
            },
            connectivity: self.connectivity,
            expansion_add: self.expansion_add,
            expansion_search: self.expansion_search,
            multi: false,
        })
    }
}

/// The record beside an index file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct IndexRecord {
    /// The technique's fingerprint.
    fingerprint: Value,
    /// The parameters it was built with.
    params: UsearchParams,
    /// How many references.
    n_refs: usize,
    /// Their length.
    dim: usize,
    /// The index file's length in bytes.
    bytes: u64,
}

/// How [`UsearchIndex::open`] brings a file in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Open {
    /// Read wholly into memory.
    Load,
    /// Memory-mapped (usearch's `view()`): pages come in as searches touch them.
    View,
}

/// An HNSW index of reference descriptors.
pub struct UsearchIndex {
    index: Index,
    record: IndexRecord,
}

/// usearch's error as this crate's, naming `path` (empty for an index in memory).
fn backend(path: &Path, e: impl std::fmt::Display) -> IndexError {
    IndexError::Backend {
        path: path.to_owned(),
        reason: e.to_string(),
    }
}

impl UsearchIndex {
    /// Builds an index of `refs` (row `i` is reference `i`) for the technique of `fingerprint`,
    /// inserting in parallel on rayon's threads.
    pub fn build(
        refs: ArrayView2<'_, f32>,
        params: UsearchParams,
        fingerprint: Value,
    ) -> Result<Self, IndexError> {
        let index = Self::with_capacity(refs.nrows(), refs.ncols(), params, fingerprint)?;
        index.add_rows(0, refs)?;
        Ok(index)
    }

    /// An empty index with room for `n_refs` descriptors of `dim` values, filled by
    /// [`add_rows`](Self::add_rows): a map too large to hold as f32 is added a block at a time.
    pub fn with_capacity(
        n_refs: usize,
        dim: usize,
        params: UsearchParams,
        fingerprint: Value,
    ) -> Result<Self, IndexError> {
        let none = Path::new("");
        let index = Index::new(&params.options(dim)?).map_err(|e| backend(none, e))?;
        index
            .reserve_capacity_and_threads(n_refs, rayon::current_num_threads())
            .map_err(|e| backend(none, e))?;
        let record = IndexRecord {
            fingerprint,
            params,
            n_refs: 0,
            dim,
            bytes: 0,
        };
        Ok(UsearchIndex { index, record })
    }

    /// Makes room for `n_refs` references in all, so an index opened with [`Open::Load`] can be
    /// added to (a long build resumed from a saved checkpoint); a memory-mapped one still refuses
    /// [`add_rows`](Self::add_rows).
    pub fn reserve(&self, n_refs: usize) -> Result<(), IndexError> {
        self.index
            .reserve_capacity_and_threads(
                n_refs.max(self.index.size()),
                rayon::current_num_threads(),
            )
            .map_err(|e| backend(Path::new(""), e))
    }

    /// Adds `rows` as references `start..start + rows.nrows()`, in parallel on rayon's threads.
    pub fn add_rows(&self, start: usize, rows: ArrayView2<'_, f32>) -> Result<(), IndexError> {
        check_dim(rows, self.record.dim)?;
        let none = Path::new("");
        (0..rows.nrows()).into_par_iter().try_for_each(|i| {
            let row = rows.row(i);
            let values = row.as_slice().map_or_else(|| row.to_vec(), <[f32]>::to_vec);
            self.index
                .add((start + i) as u64, &values)
                .map_err(|e| backend(none, e))
        })
    }

    /// Saves the index to `path` (through a temp file beside it, renamed into place) and its
    /// record to `path.json` after it.
    pub fn save(&self, path: &Path) -> Result<(), IndexError> {
        let target = vpr_data::atomic::write_target(path)?;
        let dir = vpr_data::atomic::parent_dir(&target);
        std::fs::create_dir_all(dir).map_err(|e| vpr_data::DataError::io(dir, e))?;
        let tmp = vpr_data::atomic::locked_temp_file(dir)?;
        let tmp_path = tmp.path().to_str().ok_or_else(|| IndexError::Params {
            reason: format!(
                "{}: not a UTF-8 path, which usearch needs",
                tmp.path().display()
            ),
        })?;
        self.index.save(tmp_path).map_err(|e| backend(path, e))?;
        tmp.as_file()
            .sync_all()
            .map_err(|e| vpr_data::DataError::io(path, e))?;
        tmp.persist(&target)
            .map_err(|e| vpr_data::DataError::io(path, e.error))?;
        vpr_data::atomic::sync_dir(dir);
        let bytes = std::fs::metadata(&target)
            .map_err(|e| vpr_data::DataError::io(path, e))?
            .len();
        let record = IndexRecord {
            bytes,
            n_refs: self.index.size(),
            ..self.record.clone()
        };
        vpr_data::atomic::write_atomic(&record_path(path), |w| {
            serde_json::to_writer_pretty(&mut *w, &record).map_err(std::io::Error::other)?;
            w.write_all(b"\n")
        })?;
        Ok(())
    }

    /// Opens an index saved by [`save`](Self::save), loaded or memory-mapped.
    pub fn open(path: &Path, how: Open) -> Result<Self, IndexError> {
        let record_file = record_path(path);
        let json = vpr_data::dataset::read_bounded(&record_file, 1 << 20, "index record")?;
        let record: IndexRecord =
            serde_json::from_slice(&json).map_err(|e| backend(&record_file, e))?;
        let len = std::fs::metadata(path)
            .map_err(|e| vpr_data::DataError::io(path, e))?
            .len();
        if len != record.bytes {
            return Err(backend(
                path,
                format!(
                    "{len} bytes, but its record says {} (replaced or truncated)",
                    record.bytes
                ),
            ));
        }
        let index =
            Index::new(&record.params.options(record.dim)?).map_err(|e| backend(path, e))?;
        let text = path.to_str().ok_or_else(|| IndexError::Params {
            reason: format!("{}: not a UTF-8 path, which usearch needs", path.display()),
        })?;
        match how {
            Open::Load => index.load(text),
            Open::View => index.view(text),
        }
        .map_err(|e| backend(path, e))?;
        if index.size() != record.n_refs || index.dimensions() != record.dim {
            return Err(backend(
                path,
                format!(
                    "holds {} vectors of {}, but its record says {} of {}",
                    index.size(),
                    index.dimensions(),
                    record.n_refs,
                    record.dim
                ),
            ));
        }
        let threads = rayon::current_num_threads();
        if how == Open::Load {
            index
                .reserve_capacity_and_threads(record.n_refs, threads)
                .map_err(|e| backend(path, e))?;
        }
        Ok(UsearchIndex { index, record })
    }

    /// The index's size in memory as usearch counts it (graph and vectors), in bytes.
    pub fn memory_usage(&self) -> usize {
        self.index.memory_usage()
    }

    /// The size of its file, in bytes.
    pub fn serialized_length(&self) -> usize {
        self.index.serialized_length()
    }

    /// Sets how many candidates a search keeps (recall against speed).
    pub fn set_expansion_search(&self, n: usize) {
        self.index.change_expansion_search(n);
    }

    /// The similarity a usearch distance stands for: cosine and inner-product distances are
    /// `1 - similarity`.
    fn similarity(distance: f32) -> f32 {
        1.0 - distance
    }
}

impl RefIndex for UsearchIndex {
    fn n_refs(&self) -> usize {
        self.index.size()
    }

    fn dim(&self) -> usize {
        self.record.dim
    }

    fn fingerprint(&self) -> &Value {
        &self.record.fingerprint
    }

    fn is_exact(&self) -> bool {
        false
    }

    fn search(&self, queries: ArrayView2<'_, f32>, k: usize) -> Result<Vec<Vec<Hit>>, IndexError> {
        check_dim(queries, self.dim())?;
        let k = k.min(self.n_refs());
        (0..queries.nrows())
            .into_par_iter()
            .map(|q| {
                let row = queries.row(q);
                let values = row.as_slice().map_or_else(|| row.to_vec(), <[f32]>::to_vec);
                let found = self
                    .index
                    .search(&values, k)
                    .map_err(|e| backend(Path::new(""), e))?;
                let mut hits: Vec<Hit> = found
                    .keys
                    .iter()
                    .zip(&found.distances)
                    .map(|(&key, &d)| Hit {
                        ref_idx: key as usize,
                        score: Self::similarity(d),
                    })
                    .collect();
                sort_hits(&mut hits);
                Ok(hits)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ExactIndex;
    use ndarray::Array2;

    /// Unit vectors in `clusters` clusters: a centre each, then small offsets.
    fn clustered(n: usize, dim: usize, clusters: usize, seed: u64) -> Array2<f32> {
        let mut state = seed;
        let mut next = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        };
        let centres = Array2::from_shape_fn((clusters, dim), |_| next());
        let mut m =
            Array2::from_shape_fn((n, dim), |(i, j)| centres[[i % clusters, j]] + 0.3 * next());
        for mut row in m.outer_iter_mut() {
            let norm = row.dot(&row).sqrt();
            row.mapv_inplace(|v| v / norm);
        }
        m
    }

    /// Recall@10 of `index` against the exact search, over `queries`.
    fn recall_at_10(index: &dyn RefIndex, exact: &ExactIndex, queries: ArrayView2<'_, f32>) -> f64 {
        let (found, truth) = (
            index.search(queries, 10).unwrap(),
            exact.search(queries, 10).unwrap(),
        );
        let hits: usize = found
            .iter()
            .zip(&truth)
            .map(|(f, t)| {
                f.iter()
                    .filter(|h| t.iter().any(|x| x.ref_idx == h.ref_idx))
                    .count()
            })
            .sum();
        hits as f64 / (10 * queries.nrows()) as f64
    }

    #[test]
    fn hnsw_finds_what_the_exact_search_finds_in_every_storage_and_through_a_view() {
        let refs = clustered(4000, 64, 40, 1);
        let queries = clustered(200, 64, 40, 2);
        let fingerprint = serde_json::json!({"kind": "synthetic", "dim": 64});
        let exact = ExactIndex::new(refs.clone(), Metric::Cosine, fingerprint.clone());
        let dir = tempfile::tempdir().unwrap();
        for quantization in [Quantization::F32, Quantization::F16, Quantization::I8] {
            let params = UsearchParams {
                quantization,
                expansion_search: 128,
                ..UsearchParams::default()
            };
            let built = UsearchIndex::build(refs.view(), params, fingerprint.clone()).unwrap();
            // The graph's own top 10: i8's rounding of these close unit vectors costs some.
            let recall = recall_at_10(&built, &exact, queries.view());
            let floor = if quantization == Quantization::I8 {
                0.85
            } else {
                0.95
            };
            assert!(recall >= floor, "{quantization:?}: recall@10 {recall}");
            // A shortlist of 100 rescored exactly: the target, recall@10 of 0.95 at K = 100.
            let shortlist = built.search(queries.view(), 100).unwrap();
            let rescored =
                crate::rescore(queries.view(), &shortlist, refs.view(), Metric::Cosine).unwrap();
            let truth = exact.search(queries.view(), 10).unwrap();
            let found: usize = rescored
                .iter()
                .zip(&truth)
                .map(|(r, t)| {
                    r[..10]
                        .iter()
                        .filter(|h| t.iter().any(|x| x.ref_idx == h.ref_idx))
                        .count()
                })
                .sum();
            let recall = found as f64 / 2000.0;
            assert!(
                recall >= 0.95,
                "{quantization:?}: recall@10 of 100 rescored {recall}"
            );
            let path = dir.path().join(format!("{quantization:?}.usearch"));
            built.save(&path).unwrap();
            for how in [Open::Load, Open::View] {
                let opened = UsearchIndex::open(&path, how).unwrap();
                opened.set_expansion_search(128);
                assert_eq!((opened.n_refs(), opened.dim()), (4000, 64));
                assert_eq!(opened.fingerprint(), &fingerprint);
                // The opened graph answers as the built one did.
                assert_eq!(
                    opened.search(queries.view(), 10).unwrap(),
                    built.search(queries.view(), 10).unwrap(),
                    "{quantization:?} {how:?}"
                );
            }
        }
        // A file that changed after its record is refused, naming it.
        let path = dir.path().join("F32.usearch");
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.truncate(bytes.len() - 10);
        std::fs::write(&path, bytes).unwrap();
        let err = UsearchIndex::open(&path, Open::View)
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("F32.usearch: ") && err.contains("(replaced or truncated)"),
            "{err}"
        );
        // i8 keeps directions only.
        let dot = UsearchParams {
            metric: Metric::Dot,
            quantization: Quantization::I8,
            ..UsearchParams::default()
        };
        let err = UsearchIndex::build(refs.view(), dot, Value::Null)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("use metric cosine"), "{err}");
    }

    #[test]
    fn a_build_resumed_from_a_saved_half_answers_as_one_made_at_once() {
        let refs = clustered(4000, 64, 40, 1);
        let queries = clustered(200, 64, 40, 2);
        let exact = ExactIndex::new(refs.clone(), Metric::Cosine, Value::Null);
        let params = UsearchParams {
            expansion_search: 128,
            ..UsearchParams::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let half = dir.path().join("half.usearch");
        let first = UsearchIndex::with_capacity(4000, 64, params, Value::Null).unwrap();
        first
            .add_rows(0, refs.slice(ndarray::s![..2000, ..]))
            .unwrap();
        first.save(&half).unwrap();
        drop(first);
        // A view cannot grow; a loaded index can, once it has room.
        let viewed = UsearchIndex::open(&half, Open::View).unwrap();
        assert!(
            viewed
                .add_rows(2000, refs.slice(ndarray::s![2000..2001, ..]))
                .is_err()
        );
        let resumed = UsearchIndex::open(&half, Open::Load).unwrap();
        resumed.reserve(4000).unwrap();
        resumed
            .add_rows(2000, refs.slice(ndarray::s![2000.., ..]))
            .unwrap();
        assert_eq!(resumed.n_refs(), 4000);
        let recall = recall_at_10(&resumed, &exact, queries.view());
        assert!(recall >= 0.95, "recall@10 {recall}");
        // Every reference is findable under its own index.
        let own = resumed
            .search(refs.slice(ndarray::s![1990..2010, ..]), 1)
            .unwrap();
        let found: Vec<usize> = own.iter().map(|h| h[0].ref_idx).collect();
        assert_eq!(found, (1990..2010).collect::<Vec<_>>());
    }
}
