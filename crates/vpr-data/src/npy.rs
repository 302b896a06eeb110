//! Numeric arrays on disk as `.npy` (C order), readable by `numpy.load` as they are.
//!
//! Reading checks the header's claimed size against the file before allocating, so a truncated
//! file or a header that claims more data than the file holds is an error, not an attempt.
//! Headers longer than [`MAX_HEADER_LEN`] or nesting brackets deeper than [`MAX_NESTING`] are
//! refused before the header's Python literal is parsed: `py_literal`'s parser takes time
//! exponential in the nesting (the fuzzer found a 128-byte header that took seconds), and no
//! header numpy writes comes near either bound.

use std::fs;
use std::path::Path;

use ndarray::{Array, ArrayBase, Data, Dimension, Ix2};
use ndarray_npy::npy::header::{Header, Layout};
use ndarray_npy::{ReadNpyExt, ReadableElement, WritableElement, WriteNpyExt};
use py_literal::Value as PyValue;

use crate::atomic::write_atomic;
use crate::{DataError, Result};

/// The longest header accepted, in bytes (numpy's own `max_header_size` is 10 000).
pub const MAX_HEADER_LEN: usize = 65_536;

/// The deepest nesting of brackets accepted in a header (numpy's headers nest 2 deep, a
/// structured dtype a few more).
pub const MAX_NESTING: usize = 8;

/// How deep brackets nest in a header's Python literal, outside string literals.
fn nesting(text: &[u8]) -> usize {
    let (mut depth, mut deepest, mut quote) = (0usize, 0usize, None::<u8>);
    let mut escaped = false;
    for &b in text {
        match quote {
            Some(q) => {
                if escaped {
                    escaped = false;
                } else if b == b'\\' {
                    escaped = true;
                } else if b == q {
                    quote = None;
                }
            }
            None => match b {
                b'\'' | b'"' => quote = Some(b),
                b'(' | b'[' | b'{' => {
                    depth += 1;
                    deepest = deepest.max(depth);
                }
                b')' | b']' | b'}' => depth = depth.saturating_sub(1),
                _ => {}
            },
        }
    }
    deepest
}

/// Reads a `.npy` preamble and header from `reader` (consuming exactly those bytes), refusing
/// headers beyond [`MAX_HEADER_LEN`] or [`MAX_NESTING`] before parsing them. Files too short
/// or without the magic get `ndarray-npy`'s own messages.
fn read_header(reader: &mut impl std::io::Read) -> std::result::Result<Header, String> {
    use std::io::Read as _;
    let parse = |raw: &[u8]| Header::from_reader(&mut &raw[..]).map_err(|e| e.to_string());
    let mut raw = Vec::with_capacity(12);
    let mut take = |raw: &mut Vec<u8>, n: usize| -> bool {
        let before = raw.len();
        let read = reader.by_ref().take(n as u64).read_to_end(raw);
        read.is_ok() && raw.len() == before + n
    };
    if !take(&mut raw, 8) || &raw[..6] != b"\x93NUMPY" {
        return parse(&raw);
    }
    let width = match raw[6] {
        1 => 2,
        2 | 3 => 4,
        _ => return parse(&raw),
    };
    if !take(&mut raw, width) {
        return parse(&raw);
    }
    let len = if width == 2 {
        usize::from(u16::from_le_bytes([raw[8], raw[9]]))
    } else {
        u32::from_le_bytes([raw[8], raw[9], raw[10], raw[11]]) as usize
    };
    if len > MAX_HEADER_LEN {
        return Err(format!(
            "the header claims {len} bytes (at most {MAX_HEADER_LEN})"
        ));
    }
    let start = raw.len();
    if !take(&mut raw, len) {
        return parse(&raw);
    }
    let depth = nesting(&raw[start..]);
    if depth > MAX_NESTING {
        return Err(format!(
            "the header nests brackets {depth} deep (at most {MAX_NESTING})"
        ));
    }
    parse(&raw)
}

/// The element types this project stores and reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    /// 32-bit float (`<f4`).
    F32,
    /// 64-bit float (`<f8`).
    F64,
    /// 64-bit signed integer (`<i8`).
    I64,
    /// 32-bit signed integer (`<i4`).
    I32,
    /// Unsigned byte (`|u1`).
    U8,
    /// Boolean (`|b1`).
    Bool,
    /// Python objects (`|O`): a pickle follows the header.
    Object,
}

impl DType {
    fn from_descr(descr: &str) -> Option<(DType, bool)> {
        let (order, code) = match descr.as_bytes().first() {
            Some(b'<' | b'|' | b'=') => (false, &descr[1..]),
            Some(b'>') => (true, &descr[1..]),
            _ => (false, descr),
        };
        let dtype = match code {
            "f4" => DType::F32,
            "f8" => DType::F64,
            "i8" => DType::I64,
            "i4" => DType::I32,
            "u1" => DType::U8,
            "b1" => DType::Bool,
            "O" | "O8" => DType::Object,
            _ => return None,
        };
        Some((dtype, order))
    }

    /// Bytes per element (0 for objects, whose size the pickle decides).
    pub fn size(self) -> usize {
        match self {
            DType::F64 | DType::I64 => 8,
            DType::F32 | DType::I32 => 4,
            DType::U8 | DType::Bool => 1,
            DType::Object => 0,
        }
    }
}

/// A parsed `.npy` header with the bytes of the whole file.
pub(crate) struct NpyFile {
    /// The file's bytes, header included.
    pub bytes: Vec<u8>,
    /// Offset of the first data byte.
    pub data_offset: usize,
    /// Element type and whether it is big-endian.
    pub dtype: DType,
    /// The descriptor string as written in the header.
    pub descr: String,
    /// The array's shape.
    pub shape: Vec<usize>,
}

impl NpyFile {
    /// Validates a `.npy` file's bytes: magic, header, dtype, C order, and that the data
    /// section is exactly as long as the header claims (object arrays excepted); `path` names
    /// the file in errors.
    pub(crate) fn parse(path: &Path, bytes: Vec<u8>) -> Result<Self> {
        let mut cursor = &bytes[..];
        let (dtype, descr, header_shape) = read_checked_header(path, &mut cursor)?;
        let data_offset = bytes.len() - cursor.len();
        let npy_err = |reason: String| DataError::Npy {
            path: path.to_owned(),
            reason,
        };
        if dtype != DType::Object {
            let claimed = header_shape
                .iter()
                .try_fold(dtype.size(), |acc, &d| acc.checked_mul(d))
                .ok_or_else(|| npy_err(format!("shape {header_shape:?} overflows")))?;
            let actual = bytes.len() - data_offset;
            if claimed != actual {
                return Err(npy_err(format!(
                    "header claims {claimed} data bytes for shape {header_shape:?} but the file holds {actual}{}",
                    if actual < claimed { " (truncated)" } else { "" }
                )));
            }
        }
        Ok(NpyFile {
            bytes,
            data_offset,
            dtype,
            descr,
            shape: header_shape,
        })
    }
}

/// Reads a `.npy` preamble and header from `reader` (consuming exactly those bytes) and checks
/// them: a supported dtype, little-endian, C order; `path` names the file in errors. Returns
/// the dtype, its descriptor as written and the shape.
pub(crate) fn read_checked_header(
    path: &Path,
    reader: &mut impl std::io::Read,
) -> Result<(DType, String, Vec<usize>)> {
    let npy_err = |reason: String| DataError::Npy {
        path: path.to_owned(),
        reason,
    };
    let header = read_header(reader).map_err(npy_err)?;
    let descr = match &header.type_descriptor {
        PyValue::String(s) => s.clone(),
        other => return Err(npy_err(format!("unsupported structured dtype {other}"))),
    };
    let (dtype, big_endian) = DType::from_descr(&descr).ok_or_else(|| DataError::DType {
        path: path.to_owned(),
        found: descr.clone(),
        expected: "f4, f8, i4, i8, u1, b1 or O",
    })?;
    if big_endian && dtype.size() > 1 {
        return Err(DataError::DType {
            path: path.to_owned(),
            found: descr,
            expected: "a little-endian dtype",
        });
    }
    if header.layout == Layout::Fortran {
        return Err(npy_err(
            "Fortran-ordered arrays are not supported; save in C order".into(),
        ));
    }
    Ok((dtype, descr, header.shape))
}

/// Reads an array whose element type is exactly `A`.
pub fn read_array<A, D>(path: &Path) -> Result<Array<A, D>>
where
    A: ReadableElement,
    D: Dimension,
{
    let bytes = fs::read(path).map_err(|e| DataError::io(path, e))?;
    read_array_from_bytes(path, bytes)
}

/// [`read_array`] on the bytes of a `.npy` file; `path` names the file in errors.
pub fn read_array_from_bytes<A, D>(path: &Path, bytes: Vec<u8>) -> Result<Array<A, D>>
where
    A: ReadableElement,
    D: Dimension,
{
    let file = NpyFile::parse(path, bytes)?;
    if file.dtype == DType::Object {
        return Err(DataError::DType {
            path: path.to_owned(),
            found: file.descr,
            expected: "a numeric dtype",
        });
    }
    Array::<A, D>::read_npy(&file.bytes[..]).map_err(|e| DataError::Npy {
        path: path.to_owned(),
        reason: e.to_string(),
    })
}

/// Reads a 2-D numeric array of any supported dtype as `f32`, checking every value is finite.
///
/// This is how similarity matrices and descriptors are read: users' matrices may be float64 or
/// integer, but everything downstream computes in f32.
pub fn read_matrix_f32(path: &Path) -> Result<Array<f32, Ix2>> {
    let bytes = fs::read(path).map_err(|e| DataError::io(path, e))?;
    read_matrix_f32_from_bytes(path, bytes)
}

/// [`read_matrix_f32`] on the bytes of a `.npy` file; `path` names the file in errors.
pub fn read_matrix_f32_from_bytes(path: &Path, bytes: Vec<u8>) -> Result<Array<f32, Ix2>> {
    let file = NpyFile::parse(path, bytes)?;
    if file.shape.len() != 2 {
        return Err(DataError::Shape {
            path: path.to_owned(),
            found: file.shape,
            expected: "a 2-D matrix".into(),
        });
    }
    let read_err = |e: ndarray_npy::ReadNpyError| DataError::Npy {
        path: path.to_owned(),
        reason: e.to_string(),
    };
    let matrix = match file.dtype {
        DType::F32 => Array::<f32, Ix2>::read_npy(&file.bytes[..]).map_err(read_err)?,
        DType::F64 => Array::<f64, Ix2>::read_npy(&file.bytes[..])
            .map_err(read_err)?
            .mapv(|v| v as f32),
        DType::I64 => Array::<i64, Ix2>::read_npy(&file.bytes[..])
            .map_err(read_err)?
            .mapv(|v| v as f32),
        DType::I32 => Array::<i32, Ix2>::read_npy(&file.bytes[..])
            .map_err(read_err)?
            .mapv(|v| v as f32),
        DType::U8 => Array::<u8, Ix2>::read_npy(&file.bytes[..])
            .map_err(read_err)?
            .mapv(f32::from),
        DType::Bool | DType::Object => {
            return Err(DataError::DType {
                path: path.to_owned(),
                found: file.descr,
                expected: "a numeric dtype (f4, f8, i4, i8, u1)",
            });
        }
    };
    check_finite(path, &matrix)?;
    Ok(matrix)
}

/// Errors on the first NaN or infinite value, naming its position.
pub fn check_finite(path: &Path, matrix: &Array<f32, Ix2>) -> Result<()> {
    match matrix.indexed_iter().find(|(_, v)| !v.is_finite()) {
        Some(((row, col), _)) => Err(DataError::NonFinite {
            path: path.to_owned(),
            row,
            col,
        }),
        None => Ok(()),
    }
}

/// An array as the bytes of a `.npy` file.
pub fn to_npy_bytes<A, S, D>(array: &ArrayBase<S, D>) -> Vec<u8>
where
    A: WritableElement,
    S: Data<Elem = A>,
    D: Dimension,
{
    let mut bytes = Vec::new();
    // Writing to memory cannot fail on IO, and every WritableElement has a header.
    let _ = array.write_npy(&mut bytes);
    bytes
}

/// Writes an array as `.npy` atomically (temp file, fsync, rename).
pub fn write_array<A, S, D>(path: &Path, array: &ArrayBase<S, D>) -> Result<()>
where
    A: WritableElement,
    S: Data<Elem = A>,
    D: Dimension,
{
    write_atomic(path, |w| {
        array.write_npy(w).map_err(|e| match e {
            ndarray_npy::WriteNpyError::Io(io) => io,
            other => std::io::Error::other(other.to_string()),
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array1, array};

    /// A `.npy` v1 preamble for `header` (not padded: the parser does not need it).
    fn with_header(header: &str) -> Vec<u8> {
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out
    }

    #[test]
    fn deeply_nested_headers_are_refused_before_parsing() {
        // The 128-byte header the `npy` fuzz target found: it kept py_literal's parser busy
        // for over a second (the same shape of input also stalled the `precomputed` target).
        let found = with_header(
            "{'dr, #;hape': (0,       (0,    (             [ {   [ [ {'de _oe': (0,           {'de _oe': (0,            [ {       \n",
        );
        assert_eq!(found.len(), 128);
        let err = read_matrix_f32_from_bytes(Path::new("x.npy"), found)
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "x.npy: not a valid .npy file: the header nests brackets 14 deep (at most 8)"
        );
        // Brackets inside strings do not count; numpy's own headers pass.
        assert_eq!(nesting(b"{'descr': '((((((((((', 'shape': (2, 3)}"), 2);
        assert_eq!(nesting(br#"{"a\"[[[[": [(1, [2])]}"#), 4);
        let ok = to_npy_bytes(&array![[1.0f32, 2.0]]);
        assert!(read_matrix_f32_from_bytes(Path::new("ok.npy"), ok).is_ok());
        // A header longer than any numpy writes.
        let mut long = b"\x93NUMPY\x02\x00".to_vec();
        long.extend_from_slice(&(1u32 << 30).to_le_bytes());
        let err = read_matrix_f32_from_bytes(Path::new("x.npy"), long)
            .unwrap_err()
            .to_string();
        assert!(
            err.ends_with("the header claims 1073741824 bytes (at most 65536)"),
            "{err}"
        );
    }

    #[test]
    fn round_trips_every_stored_dtype() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let f = array![[1.5f32, -2.0], [0.0, 3.25]];
        write_array(&p, &f).unwrap();
        assert_eq!(read_array::<f32, Ix2>(&p).unwrap(), f);
        assert_eq!(read_matrix_f32(&p).unwrap(), f);
        let d = array![[1.5f64, 2.0]];
        write_array(&p, &d).unwrap();
        assert_eq!(read_matrix_f32(&p).unwrap(), array![[1.5f32, 2.0]]);
        let i = Array1::from(vec![-3i64, 7, 1 << 40]);
        write_array(&p, &i).unwrap();
        assert_eq!(read_array::<i64, ndarray::Ix1>(&p).unwrap(), i);
        let b = array![[true, false]];
        write_array(&p, &b).unwrap();
        assert_eq!(read_array::<bool, Ix2>(&p).unwrap(), b);
        let u = array![[0u8, 255]];
        write_array(&p, &u).unwrap();
        assert_eq!(read_matrix_f32(&p).unwrap(), array![[0.0f32, 255.0]]);
    }

    #[test]
    fn writes_a_version_1_header_numpy_reads() {
        // numpy.save writes `…(1, 2), }` and numpy.load takes any Python dict literal, so the
        // layout that matters is the magic, the 64-byte-aligned header and the raw data.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        write_array(&p, &array![[1.0f32, 2.0]]).unwrap();
        let bytes = fs::read(&p).unwrap();
        assert_eq!(&bytes[..10], b"\x93NUMPY\x01\x00\x76\x00");
        let header = std::str::from_utf8(&bytes[10..128]).unwrap();
        assert!(header.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (1, 2)}"));
        assert!(header.ends_with(" \n"), "{header:?}");
        assert_eq!(bytes.len(), 128 + 8);
        assert_eq!(&bytes[128..], &[0, 0, 0x80, 0x3f, 0, 0, 0, 0x40]);
    }

    #[test]
    fn truncated_file_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.npy");
        write_array(&p, &Array::<f32, Ix2>::zeros((10, 10))).unwrap();
        let bytes = fs::read(&p).unwrap();
        fs::write(&p, &bytes[..bytes.len() - 7]).unwrap();
        let msg = read_matrix_f32(&p).unwrap_err().to_string();
        assert!(msg.contains("s.npy") && msg.contains("truncated"), "{msg}");
    }

    #[test]
    fn huge_claimed_shape_is_rejected_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("huge.npy");
        let mut header = Header {
            type_descriptor: PyValue::String("<f4".into()),
            layout: Layout::Standard,
            shape: vec![1_000_000, 1_000_000],
        }
        .to_bytes()
        .unwrap();
        header.extend_from_slice(&[0; 16]);
        fs::write(&p, header).unwrap();
        let msg = read_matrix_f32(&p).unwrap_err().to_string();
        assert!(msg.contains("claims 4000000000000 data bytes"), "{msg}");
    }

    #[test]
    fn non_npy_and_nan_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.npy");
        fs::write(&p, b"hello, world").unwrap();
        let msg = read_matrix_f32(&p).unwrap_err().to_string();
        assert!(
            msg.starts_with(&format!("{}: not a valid .npy file", p.display())),
            "{msg}"
        );
        write_array(&p, &array![[1.0f32, f32::NAN]]).unwrap();
        let msg = read_matrix_f32(&p).unwrap_err().to_string();
        assert!(
            msg.ends_with("non-finite value at row 0, column 1"),
            "{msg}"
        );
        write_array(&p, &Array1::from(vec![1.0f32])).unwrap();
        let msg = read_matrix_f32(&p).unwrap_err().to_string();
        assert!(msg.contains("expected a 2-D matrix"), "{msg}");
    }
}

/// Reads a 2-D float `.npy` file a block of rows at a time, holding only the block in memory.
#[derive(Debug)]
pub struct MatrixReader {
    path: std::path::PathBuf,
    file: std::io::BufReader<fs::File>,
    data_offset: u64,
    rows: usize,
    cols: usize,
    dtype: DType,
}

impl MatrixReader {
    /// Opens `path`, checking its header and that the file holds exactly the data it claims.
    pub fn open(path: &Path) -> Result<Self> {
        use std::io::{Seek, SeekFrom};
        let npy_err = |reason: String| DataError::Npy {
            path: path.to_owned(),
            reason,
        };
        let file = fs::File::open(path).map_err(|e| DataError::io(path, e))?;
        let len = file.metadata().map_err(|e| DataError::io(path, e))?.len();
        let mut file = std::io::BufReader::new(file);
        let header = read_header(&mut file).map_err(npy_err)?;
        let data_offset = file.stream_position().map_err(|e| DataError::io(path, e))?;
        let descr = match &header.type_descriptor {
            PyValue::String(s) => s.clone(),
            other => return Err(npy_err(format!("unsupported structured dtype {other}"))),
        };
        let dtype = match DType::from_descr(&descr) {
            Some((d @ (DType::F32 | DType::F64), false)) => d,
            _ => {
                return Err(DataError::DType {
                    path: path.to_owned(),
                    found: descr,
                    expected: "little-endian f4 or f8",
                });
            }
        };
        let [rows, cols] = header.shape[..] else {
            return Err(DataError::Shape {
                path: path.to_owned(),
                found: header.shape,
                expected: "a 2-D matrix".into(),
            });
        };
        if header.layout == Layout::Fortran {
            return Err(npy_err(
                "Fortran-ordered arrays are not supported; save in C order".into(),
            ));
        }
        // Rows of no values claim no bytes whatever their count, which a reader would then
        // step through one block at a time: a matrix has values.
        if cols == 0 && rows > 0 {
            return Err(npy_err(format!("shape [{rows}, 0]: rows without columns")));
        }
        let claimed = (rows as u64)
            .checked_mul(cols as u64)
            .and_then(|n| n.checked_mul(dtype.size() as u64));
        let actual = len - data_offset;
        if claimed != Some(actual) {
            return Err(npy_err(format!(
                "header claims {} data bytes for shape [{rows}, {cols}] but the file holds {actual}{}",
                claimed.map_or("more than 2^64".into(), |c| c.to_string()),
                if claimed.is_none_or(|c| actual < c) {
                    " (truncated)"
                } else {
                    ""
                }
            )));
        }
        file.seek(SeekFrom::Start(data_offset))
            .map_err(|e| DataError::io(path, e))?;
        Ok(MatrixReader {
            path: path.to_owned(),
            file,
            data_offset,
            rows,
            cols,
            dtype,
        })
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// The file being read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rows `start..start + len` as f32, checked finite.
    pub fn read_rows(&mut self, start: usize, len: usize) -> Result<Array<f32, Ix2>> {
        use std::io::{Read, Seek, SeekFrom};
        let len = len.min(self.rows.saturating_sub(start));
        let size = self.dtype.size();
        let offset = self.data_offset + (start * self.cols * size) as u64;
        self.file
            .seek(SeekFrom::Start(offset))
            .map_err(|e| DataError::io(&self.path, e))?;
        let mut bytes = vec![0u8; len * self.cols * size];
        self.file
            .read_exact(&mut bytes)
            .map_err(|e| DataError::io(&self.path, e))?;
        let values: Vec<f32> = match self.dtype {
            DType::F64 => bytes
                .chunks_exact(8)
                .map(|c| {
                    f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32
                })
                .collect(),
            _ => bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
        };
        let block =
            Array::from_shape_vec((len, self.cols), values).map_err(|e| DataError::Npy {
                path: self.path.clone(),
                reason: e.to_string(),
            })?;
        if let Some(((row, col), _)) = block.indexed_iter().find(|(_, v)| !v.is_finite()) {
            return Err(DataError::NonFinite {
                path: self.path.clone(),
                row: row + start,
                col,
            });
        }
        Ok(block)
    }
}

/// The `.npy` header bytes of a C-order little-endian f32 matrix, for writing one block by block.
pub fn f32_matrix_header(rows: usize, cols: usize) -> Vec<u8> {
    Header {
        type_descriptor: PyValue::String("<f4".into()),
        layout: Layout::Standard,
        shape: vec![rows, cols],
    }
    .to_bytes()
    .unwrap_or_default()
}

/// One input of [`concat_f32_rows`]: a C-order little-endian f32 matrix and, when its content
/// is recorded elsewhere, the sha256 its whole file must have.
#[derive(Debug, Clone, Copy)]
pub struct RowsPart<'a> {
    /// The `.npy` file.
    pub path: &'a Path,
    /// The sha256 (lower-case hex) of the whole file, checked as it is copied.
    pub sha256: Option<&'a str>,
}

/// Concatenates the rows of f32 matrices of one width into one `.npy` file at `out`, written
/// atomically and streamed a buffer at a time, so any number of rows takes the memory of one
/// buffer. Each part's header is checked before anything is written; a part whose bytes do not
/// hash to its recorded sha256 (hashed while it is copied, so what is checked is what is
/// written) fails the whole write and leaves `out` as it was. Returns the rows and columns.
pub fn concat_f32_rows(out: &Path, parts: &[RowsPart<'_>]) -> Result<(usize, usize)> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let mut shapes = Vec::with_capacity(parts.len());
    for part in parts {
        let reader = MatrixReader::open(part.path)?;
        if reader.dtype != DType::F32 {
            return Err(DataError::DType {
                path: part.path.to_owned(),
                found: "<f8".into(),
                expected: "little-endian f4",
            });
        }
        shapes.push((reader.rows, reader.cols, reader.data_offset));
    }
    let cols = shapes.first().map_or(0, |s| s.1);
    if let Some((part, shape)) = parts.iter().zip(&shapes).find(|(_, s)| s.1 != cols) {
        return Err(DataError::Shape {
            path: part.path.to_owned(),
            found: vec![shape.0, shape.1],
            expected: format!("{cols} columns, as {} has", parts[0].path.display()),
        });
    }
    let rows = shapes.iter().map(|s| s.0).sum();
    // The failure of a part is kept here and returned as itself once the write has been
    // abandoned: the write's closure can only return an `io::Error`.
    let mut failure = None;
    let written = write_atomic(out, |w| {
        w.write_all(&f32_matrix_header(rows, cols))?;
        let mut buf = vec![0u8; 1 << 20];
        for (part, &(part_rows, _, data_offset)) in parts.iter().zip(&shapes) {
            let mut file = fs::File::open(part.path)?;
            let mut hasher = Sha256::new();
            let (mut at, mut copied) = (0u64, 0u64);
            loop {
                let n = file.read(&mut buf)?;
                if n == 0 {
                    break;
                }
                hasher.update(&buf[..n]);
                let skip = data_offset.saturating_sub(at).min(n as u64) as usize;
                w.write_all(&buf[skip..n])?;
                at += n as u64;
                copied += (n - skip) as u64;
            }
            // A part replaced since its header was read could hold other rows than counted.
            if copied != (part_rows * cols * 4) as u64 {
                failure = Some(DataError::UnexpectedContent {
                    path: part.path.to_owned(),
                    expected: "the rows its header gave when first read",
                    found: format!("{copied} data bytes (changed while being read)"),
                });
                return Err(std::io::Error::other("a part changed"));
            }
            let found = hex::encode(hasher.finalize());
            if let Some(expected) = part.sha256
                && found != expected
            {
                failure = Some(DataError::UnexpectedContent {
                    path: part.path.to_owned(),
                    expected: "the bytes its record's sha256 names",
                    found: format!("sha256 {found} (changed since it was written)"),
                });
                return Err(std::io::Error::other("a part changed"));
            }
        }
        Ok(())
    });
    match (written, failure) {
        (_, Some(e)) => Err(e),
        (Err(e), None) => Err(e),
        (Ok(()), None) => Ok((rows, cols)),
    }
}

#[cfg(test)]
mod reader_tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn block_reads_equal_the_whole_and_header_matches_the_writer() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.npy");
        let m = array![[1.0f64, 2.0], [3.0, 4.0], [5.0, 6.0]];
        write_array(&p, &m).unwrap();
        let mut r = MatrixReader::open(&p).unwrap();
        assert_eq!((r.rows(), r.cols()), (3, 2));
        assert_eq!(
            r.read_rows(1, 5).unwrap(),
            array![[3.0f32, 4.0], [5.0, 6.0]]
        );
        assert_eq!(r.read_rows(0, 1).unwrap(), array![[1.0f32, 2.0]]);
        let q = dir.path().join("f.npy");
        write_array(&q, &array![[0.5f32, 1.5]]).unwrap();
        let bytes = fs::read(&q).unwrap();
        assert_eq!(&bytes[..bytes.len() - 8], &f32_matrix_header(1, 2)[..]);
    }

    #[test]
    fn concatenated_rows_equal_the_stacked_matrix_and_a_changed_part_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b, out) = (
            dir.path().join("a.npy"),
            dir.path().join("b.npy"),
            dir.path().join("out.npy"),
        );
        let top = array![[1.0f32, 2.0, 3.0], [4.0, 5.0, 6.0]];
        let bottom = array![[7.0f32, 8.0, 9.0]];
        write_array(&a, &top).unwrap();
        write_array(&b, &bottom).unwrap();
        let part = |path| RowsPart { path, sha256: None };
        assert_eq!(
            concat_f32_rows(&out, &[part(&a), part(&b)]).unwrap(),
            (3, 3)
        );
        let stacked = ndarray::concatenate![ndarray::Axis(0), top, bottom];
        assert_eq!(fs::read(&out).unwrap(), to_npy_bytes(&stacked));

        // A part that no longer hashes to its record fails, naming it, and `out` stays.
        let before = fs::read(&out).unwrap();
        let wrong = "0".repeat(64);
        let parts = [
            part(&a),
            RowsPart {
                path: &b,
                sha256: Some(&wrong),
            },
        ];
        let err = concat_f32_rows(&out, &parts).unwrap_err().to_string();
        assert!(
            err.starts_with(&format!("{}: expected", b.display())),
            "{err}"
        );
        assert_eq!(fs::read(&out).unwrap(), before);

        // Widths must agree; f64 parts are refused.
        write_array(&b, &array![[7.0f32, 8.0]]).unwrap();
        let err = concat_f32_rows(&out, &[part(&a), part(&b)])
            .unwrap_err()
            .to_string();
        assert!(err.contains("expected 3 columns"), "{err}");
        write_array(&b, &array![[7.0f64, 8.0, 9.0]]).unwrap();
        let err = concat_f32_rows(&out, &[part(&a), part(&b)])
            .unwrap_err()
            .to_string();
        assert!(err.contains("expected little-endian f4"), "{err}");
    }

    #[test]
    fn rows_without_columns_are_refused() {
        // 2^60 rows of nothing claim no data bytes; a reader would step through them forever.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("empty-rows.npy");
        fs::write(&p, f32_matrix_header(1 << 60, 0)).unwrap();
        let err = MatrixReader::open(&p).unwrap_err().to_string();
        assert!(err.contains("rows without columns"), "{err}");
    }
}
