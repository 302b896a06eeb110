//! Ground truth: which references are correct matches for each query.
//!
//! Two formats are read. VPR-Bench's `ground_truth_new.npy` is a pickled numpy object array of
//! shape (N, 2) whose rows are `[query_index, [correct ref indices]]`, with `[-1]` for a query
//! that has no true match; both Python 2 (latin-1) and Python 3 pickles are accepted. The
//! project's own CSV format is for users who build ground truth themselves:
//!
//! ```text
//! query,refs
//! 0,0 1 2
//! 1,5
//! 2,
//! ```
//!
//! one line a query in order, the correct references separated by spaces; an empty list (or
//! `-1`) means the query has no true match.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde_pickle::Value;

use crate::atomic::write_atomic;
use crate::dataset::{Gaps, read_bounded};
use crate::npy::{DType, NpyFile};
use crate::pickle::{self, PickledData};
use crate::{DataError, Result};

/// The largest ground-truth file read (1 GiB; MSLS's 1.6 M queries take tens of MiB): a device,
/// a FIFO or a larger file is refused before it is read.
pub const MAX_GROUND_TRUTH_FILE: u64 = 1 << 30;

/// The correct references of every query, as read from one file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroundTruth {
    /// The file it was read from, for error messages.
    path: PathBuf,
    /// Per query, the correct reference indices (empty: no true match), sorted and unique.
    rows: Vec<Vec<usize>>,
}

/// What [`GroundTruth::bind`] had to change to fit the dataset.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BindReport {
    /// Reference indices dropped because they lie past the last reference.
    pub dropped_refs: usize,
    /// Rows that lost at least one index that way.
    pub rows_clipped: usize,
}

impl GroundTruth {
    /// Builds ground truth from per-query lists of correct references.
    pub fn from_rows(path: impl Into<PathBuf>, rows: Vec<Vec<usize>>) -> Self {
        let rows = rows
            .into_iter()
            .map(|mut r| {
                r.sort_unstable();
                r.dedup();
                r
            })
            .collect();
        GroundTruth {
            path: path.into(),
            rows,
        }
    }

    /// Reads a ground-truth file, choosing the format by extension (`.npy` or `.csv`).
    pub fn read(path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("csv") => Self::read_csv(path),
            _ => Self::read_vpr_bench(path),
        }
    }

    /// Reads VPR-Bench's `ground_truth_new.npy` (a regular file of at most
    /// [`MAX_GROUND_TRUTH_FILE`] bytes).
    pub fn read_vpr_bench(path: &Path) -> Result<Self> {
        let bytes = read_bounded(path, MAX_GROUND_TRUTH_FILE, "a ground-truth file")?;
        Self::vpr_bench_from_bytes(path, bytes)
    }

    /// [`GroundTruth::read_vpr_bench`] on the file's bytes; `path` names the file in errors.
    pub fn vpr_bench_from_bytes(path: &Path, bytes: Vec<u8>) -> Result<Self> {
        let file = NpyFile::parse(path, bytes)?;
        if file.dtype != DType::Object {
            return Err(DataError::UnexpectedContent {
                path: path.to_owned(),
                expected: "a pickled object array (VPR-Bench ground truth)",
                found: format!("a numeric array of dtype {}", file.descr),
            });
        }
        let value = pickle::decode(path, &file.bytes[file.data_offset..])?;
        let unexpected = |found: String| DataError::UnexpectedContent {
            path: path.to_owned(),
            expected: "an object array of shape (N, 2)",
            found,
        };
        let array = pickle::as_array(&value).ok_or_else(|| unexpected(pickle::describe(&value)))?;
        let PickledData::Objects(items) = &array.data else {
            return Err(unexpected("a numeric array".into()));
        };
        if array.shape.len() != 2 || array.shape[1] != 2 || Some(items.len()) != array.len() {
            return Err(unexpected(format!("shape {:?}", array.shape)));
        }
        let mut pairs = Vec::with_capacity(array.shape[0]);
        for (row, pair) in items.chunks_exact(2).enumerate() {
            let row_err = |reason: String| DataError::GroundTruthRow {
                path: path.to_owned(),
                row,
                reason,
            };
            let query = pickle::as_int(&pair[0])
                .ok_or_else(|| row_err(format!("query index is {}", pickle::describe(&pair[0]))))?;
            let refs = ref_list(&pair[1])
                .ok_or_else(|| row_err(format!("references are {}", pickle::describe(&pair[1]))))?;
            pairs.push((query, refs));
        }
        Self::from_pairs(path, pairs)
    }

    /// Reads the project's CSV format (see the module documentation; a regular file of at most
    /// [`MAX_GROUND_TRUTH_FILE`] bytes).
    pub fn read_csv(path: &Path) -> Result<Self> {
        let bytes = read_bounded(path, MAX_GROUND_TRUTH_FILE, "a ground-truth file")?;
        let text = String::from_utf8(bytes).map_err(|_| {
            let error = std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                "stream did not contain valid UTF-8",
            );
            DataError::io(path, error)
        })?;
        Self::csv_from_str(path, &text)
    }

    /// [`GroundTruth::read_csv`] on the file's text; `path` names the file in errors.
    pub fn csv_from_str(path: &Path, text: &str) -> Result<Self> {
        // Spreadsheet programs save CSV with a byte-order mark; it is not part of the header.
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let mut pairs = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || (i == 0 && line.starts_with("query")) {
                continue;
            }
            let parse_err = |reason: String| DataError::Parse {
                path: path.to_owned(),
                line: i + 1,
                reason,
            };
            let (query, refs) = line
                .split_once(',')
                .ok_or_else(|| parse_err("expected `query,refs`".into()))?;
            let query = query
                .trim()
                .parse::<i64>()
                .map_err(|_| parse_err(format!("query index `{query}` is not an integer")))?;
            let refs = refs
                .split_whitespace()
                .map(|r| {
                    r.parse::<i64>()
                        .map_err(|_| parse_err(format!("`{r}` is not an integer")))
                })
                .collect::<Result<Vec<_>>>()?;
            pairs.push((query, refs));
        }
        Self::from_pairs(path, pairs)
    }

    /// Writes the project's CSV format atomically.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut text = String::from("query,refs\n");
        for (q, refs) in self.rows.iter().enumerate() {
            let refs: Vec<String> = refs.iter().map(usize::to_string).collect();
            let _ = writeln!(text, "{q},{}", refs.join(" "));
        }
        write_atomic(path, |w| w.write_all(text.as_bytes()))
    }

    /// Writes VPR-Bench's format atomically: an `.npy` file holding a pickled (N, 2) numpy
    /// object array of rows `[query, [correct refs]]`, `[-1]` for a query without a true match,
    /// as `np.save(path, np.array(rows, dtype=object))` writes it (pickle protocol 3, loadable
    /// with `np.load(path, allow_pickle=True)` by numpy 1 and 2).
    pub fn write_vpr_bench(&self, path: &Path) -> Result<()> {
        let bytes = vpr_bench_bytes(&self.rows);
        write_atomic(path, |w| w.write_all(&bytes))
    }

    /// Orders `(query index, raw refs)` pairs by query, checking the indices are 0..N once each
    /// and the references not negative (`-1`, VPR-Bench's "no match", is dropped); each row's
    /// references sorted, once each. `path` names the source in errors.
    pub fn from_pairs(path: &Path, pairs: Vec<(i64, Vec<i64>)>) -> Result<Self> {
        let n = pairs.len();
        let mut rows: Vec<Option<Vec<usize>>> = vec![None; n];
        for (row, (query, refs)) in pairs.into_iter().enumerate() {
            let row_err = |reason: String| DataError::GroundTruthRow {
                path: path.to_owned(),
                row,
                reason,
            };
            let slot = usize::try_from(query)
                .ok()
                .filter(|&q| q < n)
                .ok_or_else(|| row_err(format!("query index {query} is outside 0..{n}")))?;
            if rows[slot].is_some() {
                return Err(row_err(format!("query index {query} appears twice")));
            }
            let mut correct = Vec::with_capacity(refs.len());
            for r in refs {
                match r {
                    -1 => {}
                    r if r < 0 => return Err(row_err(format!("negative reference index {r}"))),
                    r => correct.push(r as usize),
                }
            }
            correct.sort_unstable();
            correct.dedup();
            rows[slot] = Some(correct);
        }
        let rows = rows.into_iter().map(Option::unwrap_or_default).collect();
        Ok(GroundTruth {
            path: path.to_owned(),
            rows,
        })
    }

    /// The file this ground truth was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of queries.
    pub fn n_queries(&self) -> usize {
        self.rows.len()
    }

    /// The correct references of `query` (empty when it has no true match).
    pub fn correct(&self, query: usize) -> &[usize] {
        self.rows.get(query).map_or(&[], Vec::as_slice)
    }

    /// Whether `ref_idx` is a correct match for `query`.
    pub fn is_correct(&self, query: usize, ref_idx: usize) -> bool {
        self.correct(query).binary_search(&ref_idx).is_ok()
    }

    /// Queries that have no true match.
    pub fn n_without_match(&self) -> usize {
        self.rows.iter().filter(|r| r.is_empty()).count()
    }

    /// The largest reference index named, if any.
    pub fn max_ref(&self) -> Option<usize> {
        self.rows.iter().filter_map(|r| r.last().copied()).max()
    }

    /// Fits this ground truth to a dataset of `n_queries` × `n_refs`.
    ///
    /// The row count must equal the query count. A reference past the last one is an error
    /// with [`Gaps::Refuse`]: a dataset missing a file, or the file of another dataset. With
    /// [`Gaps::Allow`], for VPR-Bench's files whose tolerance windows run past the last
    /// reference (GardensPointWalking's last query lists refs 197–201 of 200), such indices are
    /// dropped and counted in the report; a row whose references all lie past the end is still
    /// an error, since then the file belongs to another dataset.
    pub fn bind(
        mut self,
        n_queries: usize,
        n_refs: usize,
        gaps: Gaps,
    ) -> Result<(Self, BindReport)> {
        if self.rows.len() != n_queries {
            return Err(DataError::GroundTruthQueries {
                path: self.path,
                n_rows: self.rows.len(),
                n_queries,
            });
        }
        let mut report = BindReport::default();
        for (query, row) in self.rows.iter_mut().enumerate() {
            let keep = row.partition_point(|&r| r < n_refs);
            if keep < row.len() {
                if keep == 0 || gaps == Gaps::Refuse {
                    return Err(DataError::RefOutOfRange {
                        path: self.path.clone(),
                        query,
                        ref_idx: row[keep] as i64,
                        n_refs,
                    });
                }
                report.dropped_refs += row.len() - keep;
                report.rows_clipped += 1;
                row.truncate(keep);
            }
        }
        Ok((self, report))
    }
}

/// A row's reference list: a Python list or tuple of integers, or a numpy integer array.
fn ref_list(value: &Value) -> Option<Vec<i64>> {
    match value {
        Value::List(items) | Value::Tuple(items) => items.iter().map(pickle::as_int).collect(),
        Value::I64(i) => Some(vec![*i]),
        other => {
            let array = pickle::as_array(other)?;
            let values = array.to_f64(Path::new(""), pickle::Holds::Indices).ok()?;
            Some(values.into_iter().map(|v| v as i64).collect())
        }
    }
}

/// The `.npy` bytes of [`GroundTruth::write_vpr_bench`].
fn vpr_bench_bytes(rows: &[Vec<usize>]) -> Vec<u8> {
    let n = rows.len();
    let dict = format!("{{'descr': '|O', 'fortran_order': False, 'shape': ({n}, 2), }}");
    // numpy pads the header with spaces to a multiple of 64 bytes, ending it with a newline.
    let unpadded = 10 + dict.len() + 1;
    let header_len = dict.len() + 1 + (64 - unpadded % 64) % 64;
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header_len as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.resize(10 + header_len - 1, b' ');
    out.push(b'\n');

    // numpy.core.multiarray._reconstruct(numpy.ndarray, (0,), b'b'), then __setstate__ with
    // (1, (n, 2), dtype('O8'), False, [items]): the stream np.save pickles an object array to.
    let p = &mut out;
    p.extend_from_slice(b"\x80\x03cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n");
    p.extend_from_slice(b"K\x00\x85C\x01b\x87R(K\x01");
    pickle_int(p, n as i64);
    p.extend_from_slice(b"K\x02\x86cnumpy\ndtype\nX\x02\x00\x00\x00O8\x89\x88\x87R");
    p.extend_from_slice(b"(K\x03X\x01\x00\x00\x00|NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK?tb");
    p.extend_from_slice(b"\x89](");
    for (q, refs) in rows.iter().enumerate() {
        pickle_int(p, q as i64);
        p.extend_from_slice(b"](");
        if refs.is_empty() {
            pickle_int(p, -1);
        }
        for &r in refs {
            pickle_int(p, r as i64);
        }
        p.push(b'e');
    }
    p.extend_from_slice(b"etb.");
    out
}

/// Appends the shortest pickle opcode for an integer (BININT1, BININT2, BININT or LONG1).
fn pickle_int(out: &mut Vec<u8>, v: i64) {
    if let Ok(b) = u8::try_from(v) {
        out.extend_from_slice(&[b'K', b]);
    } else if let Ok(w) = u16::try_from(v) {
        out.push(b'M');
        out.extend_from_slice(&w.to_le_bytes());
    } else if let Ok(d) = i32::try_from(v) {
        out.push(b'J');
        out.extend_from_slice(&d.to_le_bytes());
    } else {
        out.extend_from_slice(&[0x8a, 8]);
        out.extend_from_slice(&v.to_le_bytes());
    }
}

#[cfg(test)]
mod tests {
    use std::fs;

    use super::*;

    #[test]
    fn vpr_bench_pickle_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ground_truth_new.npy");
        // Indices of every pickle integer width, and a query without a true match.
        let rows = vec![vec![0, 1], vec![], vec![255, 256, 70_000]];
        GroundTruth::from_rows(&path, rows.clone())
            .write_vpr_bench(&path)
            .unwrap();
        let back = GroundTruth::read(&path).unwrap();
        assert_eq!(back.rows, rows);
        let bytes = fs::read(&path).unwrap();
        // The .npy header is padded to 64 bytes as numpy pads it.
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        assert!(bytes[..10 + header_len].ends_with(b" \n"));
    }

    #[test]
    fn csv_with_a_byte_order_mark_reads_as_without() {
        let p = Path::new("gt.csv");
        let plain = GroundTruth::csv_from_str(p, "query,refs\n0,1\n1,0 2\n").unwrap();
        let bom = GroundTruth::csv_from_str(p, "\u{feff}query,refs\n0,1\n1,0 2\n").unwrap();
        assert_eq!(bom, plain);
    }

    #[test]
    fn csv_round_trip_and_no_match_rows() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("gt.csv");
        fs::write(&p, "query,refs\n1,5\n0,2 0 1\n2,-1\n3,\n").unwrap();
        let gt = GroundTruth::read(&p).unwrap();
        assert_eq!(gt.n_queries(), 4);
        assert_eq!(gt.correct(0), &[0, 1, 2]);
        assert_eq!(gt.correct(1), &[5]);
        assert!(gt.correct(2).is_empty() && gt.correct(3).is_empty());
        assert_eq!(gt.n_without_match(), 2);
        let q = dir.path().join("again.csv");
        gt.write_csv(&q).unwrap();
        assert_eq!(GroundTruth::read(&q).unwrap().rows, gt.rows);
    }

    #[test]
    fn csv_errors_name_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("gt.csv");
        fs::write(&p, "query,refs\n0,1\n1,x\n").unwrap();
        let msg = GroundTruth::read(&p).unwrap_err().to_string();
        assert_eq!(
            msg,
            format!("{}: line 3: `x` is not an integer", p.display())
        );
        fs::write(&p, "0,1\n0,2\n").unwrap();
        let msg = GroundTruth::read(&p).unwrap_err().to_string();
        assert!(
            msg.ends_with("ground-truth row 1: query index 0 appears twice"),
            "{msg}"
        );
    }

    #[test]
    fn bind_refuses_references_past_the_end_or_clips_them_where_allowed() {
        let gt = GroundTruth::from_rows("gt", vec![vec![0, 1], vec![1, 2, 3, 4]]);
        let msg = gt.clone().bind(2, 3, Gaps::Refuse).unwrap_err().to_string();
        assert_eq!(
            msg,
            "gt: query 1 lists reference 3, but the dataset has 3 references"
        );
        let (bound, report) = gt.clone().bind(2, 3, Gaps::Allow).unwrap();
        assert_eq!(bound.correct(1), &[1, 2]);
        assert_eq!(
            report,
            BindReport {
                dropped_refs: 2,
                rows_clipped: 1
            }
        );
        let msg = gt.clone().bind(2, 1, Gaps::Allow).unwrap_err().to_string();
        assert_eq!(
            msg,
            "gt: query 1 lists reference 1, but the dataset has 1 references"
        );
        let msg = gt.bind(3, 5, Gaps::Allow).unwrap_err().to_string();
        assert_eq!(
            msg,
            "gt: ground truth has 2 rows but the dataset has 3 queries"
        );
    }
}
