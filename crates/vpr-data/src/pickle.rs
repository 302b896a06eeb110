//! Numpy arrays inside pickles: the object arrays that VPR-Bench saves with `np.save`.
//!
//! `serde-pickle` decodes the stream; numpy's own globals (`_reconstruct`, `dtype`) are replaced
//! by their restore state, so an array arrives as its `__setstate__` tuple
//! `(version, shape, dtype, is_fortran, data)`. This module turns that tuple back into a shape and
//! either a list of Python objects or raw little-endian bytes with an element type.

use std::path::Path;

use serde_pickle::{DeOptions, Value};

use crate::{DataError, Result};

/// A numpy array recovered from a pickle.
#[derive(Debug, Clone)]
pub(crate) struct PickledArray {
    /// The array's shape.
    pub shape: Vec<usize>,
    /// The element type code (`f8`, `i8`, `f4`, `O8`…), when the pickle still carries it.
    ///
    /// A pickle defines each dtype once and refers to it later by memo; the first definition is
    /// replaced by its restore state, which keeps only the byte order. Then this is `None`.
    pub type_code: Option<String>,
    /// The elements.
    pub data: PickledData,
}

/// What a numeric array holds, which decides its element type when the pickle does not say.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Holds {
    /// Indices (integers, possibly stored as floats).
    Indices,
    /// Scores (floats).
    Scores,
}

/// The element storage of a [`PickledArray`].
#[derive(Debug, Clone)]
pub(crate) enum PickledData {
    /// An object array: one Python value per element, in C order.
    Objects(Vec<Value>),
    /// A numeric array: its raw bytes, in C order.
    Bytes(Vec<u8>),
}

/// Decodes a pickle stream with the options every numpy pickle needs, once it is known to stay
/// within [`pickle_bounds`](crate::pickle_bounds)' depth and size bounds.
pub(crate) fn decode(path: &Path, bytes: &[u8]) -> Result<Value> {
    crate::pickle_bounds::check(bytes).map_err(|(offset, breach)| DataError::PickleBounds {
        path: path.to_owned(),
        offset,
        reason: breach.to_string(),
    })?;
    let options = DeOptions::new()
        .replace_unresolved_globals()
        .keep_restore_state();
    serde_pickle::value_from_slice(bytes, options).map_err(|e| DataError::Pickle {
        path: path.to_owned(),
        reason: e.to_string(),
    })
}

/// A short description of a value for error messages.
pub(crate) fn describe(value: &Value) -> String {
    if let Some(array) = as_array(value) {
        return format!("a numpy array of shape {:?}", array.shape);
    }
    match value {
        Value::None => "None".into(),
        Value::Bool(_) => "a bool".into(),
        Value::I64(_) | Value::Int(_) => "an integer".into(),
        Value::F64(_) => "a float".into(),
        Value::Bytes(b) => format!("{} bytes", b.len()),
        Value::String(_) => "a string".into(),
        Value::List(l) => format!("a list of {}", l.len()),
        Value::Tuple(t) => format!("a tuple of {}", t.len()),
        Value::Set(_) | Value::FrozenSet(_) => "a set".into(),
        Value::Dict(_) => "a dict".into(),
    }
}

/// A Python string or (Python 2) byte string as text.
pub(crate) fn as_text(value: &Value) -> Option<String> {
    match value {
        Value::String(s) => Some(s.clone()),
        Value::Bytes(b) => Some(b.iter().map(|&c| c as char).collect()),
        _ => None,
    }
}

/// A Python integer as `i64`.
pub(crate) fn as_int(value: &Value) -> Option<i64> {
    match value {
        Value::I64(i) => Some(*i),
        _ => None,
    }
}

/// Recovers a numpy array from its restore-state tuple, or `None` if `value` is not one.
pub(crate) fn as_array(value: &Value) -> Option<PickledArray> {
    let Value::Tuple(state) = value else {
        return None;
    };
    let [version, shape, dtype, fortran, data] = state.as_slice() else {
        return None;
    };
    if as_int(version) != Some(1) || !matches!(fortran, Value::Bool(false)) {
        return None;
    }
    let Value::Tuple(dims) = shape else {
        return None;
    };
    let shape = dims
        .iter()
        .map(|d| as_int(d).and_then(|d| usize::try_from(d).ok()))
        .collect::<Option<Vec<_>>>()?;
    let type_code = match dtype {
        // `dtype('f8', 0, 1)`'s arguments, where the dtype was a memo reference.
        Value::Tuple(args) if args.len() == 3 => as_text(&args[0]),
        _ => None,
    };
    let data = match data {
        Value::List(items) => PickledData::Objects(items.clone()),
        Value::Bytes(bytes) => PickledData::Bytes(bytes.clone()),
        Value::String(s) => PickledData::Bytes(s.chars().map(|c| c as u32 as u8).collect()),
        _ => return None,
    };
    Some(PickledArray {
        shape,
        type_code,
        data,
    })
}

impl PickledArray {
    /// Number of elements the shape calls for; `None` when the product overflows.
    pub fn len(&self) -> Option<usize> {
        self.shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d))
    }

    /// Decodes a numeric array as `f64` values.
    ///
    /// Where the pickle no longer names the element type, it is inferred from the byte count
    /// and what the array holds: 4 bytes an element is float32; 8 bytes is float64 for scores.
    /// For indices, 8 bytes is int64 unless some value read that way lies outside
    /// [-1, 2³²) — the bit pattern of a float64 holding an integer (VPR-Bench stores some index
    /// arrays as float64) — in which case it is float64.
    pub fn to_f64(&self, path: &Path, kind: Holds) -> Result<Vec<f64>> {
        let unexpected = |found: String| DataError::UnexpectedContent {
            path: path.to_owned(),
            expected: "a numeric numpy array",
            found,
        };
        let PickledData::Bytes(bytes) = &self.data else {
            return Err(unexpected("an object array".into()));
        };
        let n = self.len().unwrap_or(0);
        if n == 0 || bytes.len() % n != 0 {
            return Err(unexpected(format!(
                "{} bytes for shape {:?}",
                bytes.len(),
                self.shape
            )));
        }
        let size = bytes.len() / n;
        let words = || {
            bytes
                .chunks_exact(8)
                .map(|c| u64::from_le_bytes(c.try_into().unwrap_or_default()))
        };
        let code = match (&self.type_code, size, kind) {
            (Some(code), _, _) => code.trim_start_matches(['<', '|', '=']).to_owned(),
            (None, 4, _) => "f4".into(),
            (None, 8, Holds::Scores) => "f8".into(),
            (None, 8, Holds::Indices) => {
                let as_int_fits = words().all(|w| (-1..1i64 << 32).contains(&(w as i64)));
                if as_int_fits { "i8" } else { "f8" }.into()
            }
            (None, other, _) => return Err(unexpected(format!("{other}-byte elements"))),
        };
        let values = match (code.as_str(), size) {
            ("f4", 4) => bytes
                .chunks_exact(4)
                .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            ("f8", 8) => words().map(f64::from_bits).collect(),
            ("i8", 8) => words().map(|w| w as i64 as f64).collect(),
            ("i4", 4) => bytes
                .chunks_exact(4)
                .map(|c| f64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            (code, size) => {
                return Err(unexpected(format!("dtype {code} of {size}-byte elements")));
            }
        };
        Ok(values)
    }
}
