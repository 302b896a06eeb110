//! Sharded describing: one side of a dataset described in contiguous ranges by separate
//! processes (a scheduler's array tasks), each range an atomic `.npy` with a record of what made
//! it, and the ranges merged once every record has been checked against the others.
//!
//! A shards folder holds `shard-IIIII-of-NNNNN.npy` and its `.json` [`ShardRecord`] for each
//! shard described. The record says which technique (its name and whole fingerprint, learned
//! state's checksums included), which dataset (name and content checksum), which side, how many
//! images and rows, which rows, and the `.npy` file's sha256; the record is written last, so a
//! shard without one is not done. A shard describes its range a part at a time into a hidden
//! folder beside its files, each part saved with its own record, so a shard that was killed
//! resumes from the parts it finished. A shard never learns: it builds its technique with
//! [`crate::Training::KeptOnly`], from the state one fit put in the store before the shards ran.

use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use ndarray::Array2;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use vpr_data::npy::{RowsPart, concat_f32_rows, write_array};
use vpr_descriptors::describe_all;

use crate::stage::{Side, StageDataset};
use crate::technique::Built;
use crate::{Pipeline, PipelineError, Result};

/// The most shards one side is split into (five digits in the file names).
pub const MAX_SHARDS: usize = 99_999;

/// The version of [`ShardRecord`]'s format.
pub const RECORD_FORMAT: u32 = 1;

/// The largest record file read (records are a few kilobytes; a fingerprint with a manifest's
/// parameters stays far below this).
const MAX_RECORD_BYTES: u64 = 1 << 20;

/// Shard `index` of `count`: the images `index * n / count .. (index + 1) * n / count` of `n`,
/// so shards differ in size by at most one image and cover every image once, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    index: usize,
    count: usize,
}

impl Shard {
    /// The one shard of an unsharded run, `0/1`.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count`, checked: `1 <= count <= MAX_SHARDS` and `index < count`.
    pub fn new(index: usize, count: usize) -> Result<Self> {
        let bad = |reason: String| PipelineError::BadShard {
            text: format!("{index}/{count}"),
            reason,
        };
        if count == 0 || count > MAX_SHARDS {
            return Err(bad(format!("the count must be 1 to {MAX_SHARDS}")));
        }
        if index >= count {
            return Err(bad(format!(
                "the index counts from 0, so it must be below {count}"
            )));
        }
        Ok(Shard { index, count })
    }

    /// Which shard, from 0.
    pub fn index(self) -> usize {
        self.index
    }

    /// Of how many.
    pub fn count(self) -> usize {
        self.count
    }

    /// Its images among `n`.
    pub fn range(self, n: usize) -> Range<usize> {
        // In u128, since index * n overflows usize for large maps split finely only in theory,
        // but a range must never be wrong.
        let at = |i: usize| (i as u128 * n as u128 / self.count as u128) as usize;
        at(self.index)..at(self.index + 1)
    }

    /// Its file names' stem, `shard-IIIII-of-NNNNN`.
    pub fn stem(self) -> String {
        format!("shard-{:05}-of-{:05}", self.index, self.count)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = PipelineError;

    fn from_str(text: &str) -> Result<Self> {
        let bad = |reason: &str| PipelineError::BadShard {
            text: text.to_owned(),
            reason: reason.to_owned(),
        };
        let (index, count) = text
            .split_once('/')
            .ok_or_else(|| bad("expected INDEX/COUNT, as 2/7"))?;
        let number = |s: &str| {
            s.trim()
                .parse::<usize>()
                .map_err(|_| bad("expected INDEX/COUNT, two whole numbers, as 2/7"))
        };
        Shard::new(number(index)?, number(count)?).map_err(|e| match e {
            PipelineError::BadShard { reason, .. } => bad(&reason),
            other => other,
        })
    }
}

/// What one shard (or one part of a shard) holds and what made it: the `.json` beside its
/// `.npy`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardRecord {
    /// [`RECORD_FORMAT`].
    pub format: u32,
    /// The technique's manifest name.
    pub technique: String,
    /// Everything that determines what the technique computes, learned state's checksums
    /// included ([`Built::fingerprint`]).
    pub fingerprint: Value,
    /// The dataset's name.
    pub dataset: String,
    /// Its content checksum.
    pub dataset_checksum: String,
    /// Which images.
    pub side: Side,
    /// How many images that side has.
    pub n_images: usize,
    /// The descriptors' length.
    pub dim: usize,
    /// `[index, count]` of the shard.
    pub shard: [usize; 2],
    /// The images `[start, end)` this file describes.
    pub rows: [usize; 2],
    /// sha256 of the `.npy` file (lower-case hex).
    pub sha256: String,
    /// Its length in bytes.
    pub bytes: u64,
}

impl ShardRecord {
    /// The first field, other than which rows and which file, on which `self` and `other`
    /// disagree, with both values: records that agree on all of them were made by one
    /// technique, on one side of one dataset, split one way.
    fn disagreement(&self, other: &ShardRecord) -> Option<(String, String, String)> {
        let differs = |what: &str, a: String, b: String| (a != b).then(|| (what.to_owned(), a, b));
        // The technique's identity first: a parameter that changed is the cause, the length
        // or count that then differs only its effect.
        differs("format", self.format.to_string(), other.format.to_string())
            .or_else(|| differs("technique", self.technique.clone(), other.technique.clone()))
            .or_else(|| {
                first_difference(&self.fingerprint, &other.fingerprint, "fingerprint".into())
            })
            .or_else(|| {
                differs(
                    "dataset checksum",
                    format!("{} {}", self.dataset, self.dataset_checksum),
                    format!("{} {}", other.dataset, other.dataset_checksum),
                )
            })
            .or_else(|| differs("side", self.side.name().into(), other.side.name().into()))
            .or_else(|| {
                differs(
                    "image count",
                    self.n_images.to_string(),
                    other.n_images.to_string(),
                )
            })
            .or_else(|| {
                differs(
                    "descriptor length",
                    self.dim.to_string(),
                    other.dim.to_string(),
                )
            })
            .or_else(|| {
                differs(
                    "shard count",
                    self.shard[1].to_string(),
                    other.shard[1].to_string(),
                )
            })
    }

    /// Reads a record file.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = vpr_data::dataset::read_bounded(path, MAX_RECORD_BYTES, "shard record")?;
        serde_json::from_slice(&bytes).map_err(|e| {
            PipelineError::Data(vpr_data::DataError::Parse {
                path: path.to_owned(),
                line: e.line(),
                reason: e.to_string(),
            })
        })
    }

    /// Writes it atomically as pretty JSON.
    fn write(&self, path: &Path) -> Result<()> {
        Ok(vpr_data::atomic::write_atomic(path, |w| {
            serde_json::to_writer_pretty(&mut *w, self).map_err(std::io::Error::other)?;
            w.write_all(b"\n")
        })?)
    }

    /// Whether `npy` is the file this record describes (its length, then its sha256).
    fn describes(&self, npy: &Path) -> Result<bool> {
        match std::fs::metadata(npy) {
            Ok(m) if m.is_file() && m.len() == self.bytes => {
                Ok(vpr_data::dataset::file_sha256(npy)? == self.sha256)
            }
            _ => Ok(false),
        }
    }
}

/// Where two fingerprints first differ (a path of keys and indices, with both values), so a
/// mismatch names the parameter or learned checksum that changed rather than two blobs.
fn first_difference(a: &Value, b: &Value, at: String) -> Option<(String, String, String)> {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            keys.into_iter().find_map(|k| {
                let (va, vb) = (x.get(k), y.get(k));
                let at = format!("{at}.{k}");
                match (va, vb) {
                    (Some(va), Some(vb)) => first_difference(va, vb, at),
                    _ => Some((at, show(va), show(vb))),
                }
            })
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (va, vb))| first_difference(va, vb, format!("{at}[{i}]"))),
        _ if a == b => None,
        _ => Some((at, a.to_string(), b.to_string())),
    }
}

/// A JSON value in a message, or that it is absent.
fn show(value: Option<&Value>) -> String {
    value.map_or_else(|| "(absent)".to_owned(), Value::to_string)
}

/// What [`Pipeline::describe_shard`] did.
#[derive(Debug)]
pub struct ShardOutcome {
    /// The shard's record, as written (or as found).
    pub record: ShardRecord,
    /// Its `.npy` file.
    pub path: PathBuf,
    /// Whether the shard was already complete, so nothing ran.
    pub already_done: bool,
    /// Images whose rows came from parts an earlier, interrupted run finished.
    pub resumed_rows: usize,
    /// Images described now.
    pub described_rows: usize,
}

/// Whether `name` is a shard record's file name, `shard-IIIII-of-NNNNN.json` exactly (a
/// merged matrix's `….npy.json` beside the shards is not one).
fn is_record_name(name: &str) -> bool {
    let digits = |s: &str| s.len() == 5 && s.bytes().all(|b| b.is_ascii_digit());
    name.strip_prefix("shard-")
        .and_then(|rest| rest.strip_suffix(".json"))
        .and_then(|rest| rest.split_once("-of-"))
        .is_some_and(|(i, n)| digits(i) && digits(n))
}

/// The record files of shards in `dir` (`shard-IIIII-of-NNNNN.json`), sorted by name.
fn shard_records(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| vpr_data::DataError::io(dir, e))?;
    let mut records = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| vpr_data::DataError::io(dir, e))?.path();
        if path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(is_record_name)
        {
            records.push(path);
        }
    }
    records.sort();
    Ok(records)
}

/// Refuses `record` unless it agrees with `expected` (the run's own, or the first shard's),
/// naming the file it came from and the one it is compared with.
fn check_agrees(
    record: &ShardRecord,
    path: &Path,
    expected: &ShardRecord,
    other: &str,
) -> Result<()> {
    match record.disagreement(expected) {
        None => Ok(()),
        Some((what, found, expected)) => Err(PipelineError::ShardMismatch {
            path: path.to_owned(),
            what,
            found,
            other: other.to_owned(),
            expected,
        }),
    }
}

/// Which shard of which side [`Pipeline::describe_shard`] describes, and where.
#[derive(Debug, Clone, Copy)]
pub struct ShardJob<'a> {
    /// Which images of the dataset.
    pub side: Side,
    /// Which of them.
    pub shard: Shard,
    /// The shards folder (made if absent).
    pub dir: &'a Path,
    /// Images described between checkpoints (at least 1).
    pub part_rows: usize,
}

impl ShardRecord {
    /// This record's content fields filled in from the file it describes, written beside it.
    fn seal(mut self, npy: &Path, json: &Path) -> Result<Self> {
        self.bytes = std::fs::metadata(npy)
            .map_err(|e| vpr_data::DataError::io(npy, e))?
            .len();
        self.sha256 = vpr_data::dataset::file_sha256(npy)?;
        self.write(json)?;
        Ok(self)
    }
}

impl Pipeline {
    /// Describes shard `job.shard` of one side of `sd` with `built` into the shards folder
    /// `job.dir`. Records already in the folder must agree with this run (technique,
    /// fingerprint, dataset, side, shard count), else nothing is done; a shard already complete
    /// is left as it is; a part an interrupted run finished (its record matching its bytes) is
    /// kept, the others described.
    pub fn describe_shard(
        &self,
        sd: &StageDataset,
        name: &str,
        built: &Built,
        job: &ShardJob<'_>,
    ) -> Result<ShardOutcome> {
        let technique = built.technique(name)?;
        let paths = match job.side {
            Side::Query => sd.ds.queries(),
            Side::Ref => sd.ds.refs(),
        };
        let range = job.shard.range(paths.len());
        let plan = ShardRecord {
            format: RECORD_FORMAT,
            technique: name.to_owned(),
            fingerprint: built.fingerprint(),
            dataset: sd.ds.name().to_owned(),
            dataset_checksum: sd.checksum.clone(),
            side: job.side,
            n_images: paths.len(),
            dim: technique.dim(),
            shard: [job.shard.index, job.shard.count],
            rows: [range.start, range.end],
            sha256: String::new(),
            bytes: 0,
        };
        let stem = job.shard.stem();
        let (npy, json) = (
            job.dir.join(format!("{stem}.npy")),
            job.dir.join(format!("{stem}.json")),
        );
        let side = job.side.name();
        let run = format!("this run ({name} on {} {side})", sd.ds.name());
        check_folder(job.dir, &json, &plan, &run)?;
        if json.is_file() {
            let done = ShardRecord::read(&json)?;
            if done.rows == plan.rows && done.describes(&npy)? {
                return Ok(ShardOutcome {
                    record: done,
                    path: npy,
                    already_done: true,
                    resumed_rows: 0,
                    described_rows: 0,
                });
            }
        }
        let parts_dir = job.dir.join(format!(".{stem}.parts"));
        let load = |i: usize| -> Result<_> { Ok(vpr_data::dataset::load_image(&paths[i])?) };
        let bar = self.observer().start(
            range.len() as u64,
            &format!("{name} {side} shard {}", job.shard),
        );
        let tick = || bar.inc();
        let (mut parts, mut resumed_rows) = (Vec::new(), 0);
        let step = job.part_rows.max(1);
        for start in range.clone().step_by(step) {
            let rows = start..(start + step).min(range.end);
            let record = ShardRecord {
                rows: [rows.start, rows.end],
                ..plan.clone()
            };
            let part = parts_dir.join(format!("rows-{:010}-{:010}", rows.start, rows.end));
            let (npy, json) = (part.with_extension("npy"), part.with_extension("json"));
            let record = match kept_part(&record, &npy, &json)? {
                Some(kept) => {
                    resumed_rows += rows.len();
                    rows.clone().for_each(|_| tick());
                    kept
                }
                None => {
                    let described =
                        describe_all(technique, rows.len(), |i| load(rows.start + i), &tick)?;
                    write_array(&npy, &described)?;
                    record.seal(&npy, &json)?
                }
            };
            parts.push((npy, record.sha256));
        }
        bar.finish();
        join_parts(&npy, &parts, plan.dim)?;
        let record = plan.seal(&npy, &json)?;
        if parts_dir.is_dir()
            && let Err(e) = std::fs::remove_dir_all(&parts_dir)
        {
            tracing::warn!(error = %e, "{}: parts not removed", parts_dir.display());
        }
        Ok(ShardOutcome {
            record,
            path: npy,
            already_done: false,
            resumed_rows,
            described_rows: range.len() - resumed_rows,
        })
    }
}

/// Refuses a run whose plan disagrees with the shards folder `dir`: with its own record
/// (`own`) if there is one, and with one other shard's. Each record agrees with every other or
/// the merge refuses them, so one comparison tells a run of another technique, side or count;
/// comparing with all of them would make an array of N shards read N² records.
fn check_folder(dir: &Path, own: &Path, plan: &ShardRecord, run: &str) -> Result<()> {
    if !dir.is_dir() {
        return Ok(());
    }
    let other = shard_records(dir)?.into_iter().find(|p| p != own);
    for path in [Some(own.to_owned()).filter(|p| p.is_file()), other]
        .into_iter()
        .flatten()
    {
        check_agrees(&ShardRecord::read(&path)?, &path, plan, run)?;
    }
    Ok(())
}

/// The record of a part an interrupted run finished, when its record is `expected`'s (but for
/// the content fields) and describes its bytes; `None` when it must be described again.
fn kept_part(expected: &ShardRecord, npy: &Path, json: &Path) -> Result<Option<ShardRecord>> {
    let Ok(kept) = ShardRecord::read(json) else {
        return Ok(None);
    };
    let same = kept
        == ShardRecord {
            sha256: kept.sha256.clone(),
            bytes: kept.bytes,
            ..expected.clone()
        };
    Ok((same && kept.describes(npy)?).then_some(kept))
}

/// A shard's `.npy` at `npy` from its parts (each with the sha256 its record gives), or with
/// no parts (more shards than images) a matrix of no rows of `dim` columns.
fn join_parts(npy: &Path, parts: &[(PathBuf, String)], dim: usize) -> Result<()> {
    if parts.is_empty() {
        write_array(npy, &Array2::<f32>::zeros((0, dim)))?;
        return Ok(());
    }
    let inputs: Vec<RowsPart<'_>> = parts
        .iter()
        .map(|(path, sha)| RowsPart {
            path,
            sha256: Some(sha),
        })
        .collect();
    concat_f32_rows(npy, &inputs)?;
    Ok(())
}

/// One shard of a merge, checked: its record agrees with the first's, has the rows its index
/// gives and the file name its index gives, and its `.npy` has the shape the record says.
fn checked_shard(
    dir: &Path,
    path: &Path,
    first: &ShardRecord,
    first_path: &Path,
) -> Result<(Shard, PathBuf, ShardRecord)> {
    let record = ShardRecord::read(path)?;
    check_agrees(&record, path, first, &first_path.display().to_string())?;
    let shard = Shard::new(record.shard[0], record.shard[1])?;
    let expected = shard.range(first.n_images);
    if record.rows != [expected.start, expected.end]
        || path != dir.join(format!("{}.json", shard.stem()))
    {
        return Err(PipelineError::ShardMismatch {
            path: path.to_owned(),
            what: "rows".into(),
            found: format!("{:?} as shard {shard}", record.rows),
            other: "its shard index and file name".into(),
            expected: format!("{expected:?}, the rows of shard {shard}"),
        });
    }
    let npy = path.with_extension("npy");
    let reader = vpr_data::npy::MatrixReader::open(&npy)?;
    if (reader.rows(), reader.cols()) != (expected.len(), record.dim) {
        return Err(PipelineError::Data(vpr_data::DataError::Shape {
            path: npy,
            found: vec![reader.rows(), reader.cols()],
            expected: format!(
                "{} rows of {}, as its record says",
                expected.len(),
                record.dim
            ),
        }));
    }
    Ok((shard, npy, record))
}

/// What [`merge_shards`] wrote: the merged matrix's record (the shards' common fields, all
/// rows, its own sha256), also written beside it as `FILE.json`.
pub type MergedRecord = ShardRecord;

/// Where [`merge_shards`] writes the record of a merged matrix `out`: `out` with `.json`
/// appended, which never names `out` itself.
pub fn merged_record_path(out: &Path) -> PathBuf {
    vpr_data::atomic::beside(out, ".json")
}

/// Merges the shards in `dir` into one `.npy` at `out` (and its record, see
/// [`merged_record_path`]): every record must agree with the first (technique, fingerprint with
/// its learned checksums, dataset, side, counts), every shard of the count must be there with
/// exactly the rows its index gives, and every shard's bytes must hash to its record (checked as
/// they are copied). Nothing is written unless all of that holds; rows are streamed, so merging
/// takes the memory of a buffer whatever the size.
pub fn merge_shards(dir: &Path, out: &Path) -> Result<MergedRecord> {
    let paths = shard_records(dir)?;
    let Some(first_path) = paths.first() else {
        return Err(PipelineError::NoShards {
            dir: dir.to_owned(),
        });
    };
    let first = ShardRecord::read(first_path)?;
    let count = first.shard[1];
    let mut shards: Vec<Option<(PathBuf, ShardRecord)>> = vec![None; count.min(MAX_SHARDS)];
    for path in &paths {
        let (shard, npy, record) = checked_shard(dir, path, &first, first_path)?;
        shards[shard.index] = Some((npy, record));
    }
    let missing: Vec<usize> = (0..count).filter(|&i| shards[i].is_none()).collect();
    if !missing.is_empty() {
        return Err(PipelineError::ShardsMissing {
            dir: dir.to_owned(),
            missing,
            count,
        });
    }
    let shards: Vec<(PathBuf, ShardRecord)> = shards.into_iter().flatten().collect();
    let inputs: Vec<RowsPart<'_>> = shards
        .iter()
        .map(|(path, record)| RowsPart {
            path,
            sha256: Some(&record.sha256),
        })
        .collect();
    concat_f32_rows(out, &inputs)?;
    let merged = ShardRecord {
        shard: [0, count],
        rows: [0, first.n_images],
        bytes: std::fs::metadata(out)
            .map_err(|e| vpr_data::DataError::io(out, e))?
            .len(),
        sha256: vpr_data::dataset::file_sha256(out)?,
        ..first
    };
    merged.write(&merged_record_path(out))?;
    Ok(merged)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_every_image_once_in_order_and_differ_by_at_most_one() {
        for n in [0usize, 1, 2, 7, 111, 1_000_003] {
            for count in [1usize, 2, 3, 7, 64] {
                let ranges: Vec<Range<usize>> = (0..count)
                    .map(|i| Shard::new(i, count).unwrap().range(n))
                    .collect();
                assert_eq!(ranges[0].start, 0);
                assert_eq!(ranges[count - 1].end, n);
                for pair in ranges.windows(2) {
                    assert_eq!(pair[0].end, pair[1].start);
                }
                let sizes: Vec<usize> = ranges.iter().map(|r| r.len()).collect();
                let (lo, hi) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
                assert!(hi - lo <= 1, "{n} in {count}: {sizes:?}");
            }
        }
        assert_eq!(Shard::WHOLE.range(5), 0..5);
    }

    #[test]
    fn shard_arguments_are_checked() {
        assert_eq!("2/7".parse::<Shard>().unwrap(), Shard::new(2, 7).unwrap());
        assert_eq!(
            "2/7".parse::<Shard>().unwrap().stem(),
            "shard-00002-of-00007"
        );
        for (text, says) in [
            ("7/7", "must be below 7"),
            ("0/0", "count must be 1 to"),
            ("3", "expected INDEX/COUNT"),
            ("-1/3", "two whole numbers"),
            ("1/100000", "count must be 1 to 99999"),
        ] {
            let err = text.parse::<Shard>().unwrap_err().to_string();
            assert!(err.starts_with(&format!("shard `{text}`: ")), "{err}");
            assert!(err.contains(says), "{text}: {err}");
        }
    }

    #[test]
    fn fingerprints_differ_where_a_learned_checksum_changed() {
        let a =
            serde_json::json!({"kind": "densevlad", "learned": {"vocabulary": "aa", "pca": "bb"}});
        let b =
            serde_json::json!({"kind": "densevlad", "learned": {"vocabulary": "aa", "pca": "cc"}});
        let (at, found, expected) = first_difference(&a, &b, "fingerprint".into()).unwrap();
        assert_eq!(at, "fingerprint.learned.pca");
        assert_eq!((found.as_str(), expected.as_str()), ("\"bb\"", "\"cc\""));
        assert!(first_difference(&a, &a, "fingerprint".into()).is_none());
        let c = serde_json::json!({"kind": "densevlad"});
        let (at, found, _) = first_difference(&c, &a, "f".into()).unwrap();
        assert_eq!((at.as_str(), found.as_str()), ("f.learned", "(absent)"));
    }
}
