//! numpy arguments checked once at the boundary: float32 matrices borrowed without copies, images
//! as arrays or paths, ground truth as a file or rows of indices.

use std::path::{Path, PathBuf};

use image::{DynamicImage, GrayImage, RgbImage};
use ndarray::{ArrayView2, ArrayView3};
use numpy::{
    PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use vpr_data::GroundTruth;

use crate::error::{Error, Result};

/// A shape as Python prints it: `(2, 3)`, `(5,)`.
fn shape_text(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => {
            let sides: Vec<String> = shape.iter().map(usize::to_string).collect();
            format!("({})", sides.join(", "))
        }
    }
}

/// What `obj` is, for a message: an array's dtype and shape, else its Python type.
fn describe_object(obj: &Bound<'_, PyAny>) -> String {
    match obj.cast::<PyUntypedArray>() {
        Ok(a) => format!("a {} array of shape {}", a.dtype(), shape_text(a.shape())),
        Err(_) => format!(
            "a {}",
            obj.get_type()
                .name()
                .map_or_else(|_| "value".to_owned(), |n| n.to_string())
        ),
    }
}

/// Refuses an array that repeats its memory along an axis (a stride of 0, as
/// `numpy.broadcast_to` makes): it claims more elements than it holds, and what is computed
/// from it would be allocated at the claimed size.
fn refuse_broadcast(a: &Bound<'_, PyUntypedArray>, what: &str) -> Result<()> {
    // An empty array holds nothing to repeat, whatever strides numpy gives it.
    let repeated = !a.is_empty()
        && a.shape()
            .iter()
            .zip(a.strides())
            .any(|(&len, &stride)| len > 1 && stride == 0);
    if repeated {
        return Err(Error::value(format!(
            "{what}: a broadcast array of shape {} (a stride of 0): pass a copy (numpy.ascontiguousarray)",
            shape_text(a.shape())
        )));
    }
    Ok(())
}

/// `obj` as a 2-d float32 array, borrowed: any strides, no copy. Anything else (float64, 1-d,
/// a list, a broadcast view) is a `ValueError` naming `what`, since converting would hide a copy
/// of a large matrix.
pub fn matrix<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<PyReadonlyArray2<'py, f32>> {
    match obj.cast::<PyArray2<f32>>() {
        Ok(a) => {
            refuse_broadcast(a.as_untyped(), what)?;
            Ok(a.try_readonly()
                .map_err(|e| Error::value(format!("{what}: {e}")))?)
        }
        Err(_) => Err(Error::value(format!(
            "{what}: expected a 2-d float32 array, got {} (convert with .astype(numpy.float32))",
            describe_object(obj)
        ))
        .into()),
    }
}

/// Each of `objs` as [`matrix`], the i-th named `what i`.
pub fn matrices<'py>(
    objs: &[Bound<'py, PyAny>],
    what: &str,
) -> PyResult<Vec<PyReadonlyArray2<'py, f32>>> {
    objs.iter()
        .enumerate()
        .map(|(i, m)| matrix(m, &format!("{what} {i}")))
        .collect()
}

/// Views of borrowed matrices, to be used without the GIL.
pub fn views<'a>(arrays: &'a [PyReadonlyArray2<'_, f32>]) -> Vec<ArrayView2<'a, f32>> {
    arrays.iter().map(|a| a.as_array()).collect()
}

/// One image to describe, borrowed from Python.
pub enum ImageArg<'py> {
    /// An `(H, W, 3)` uint8 array, RGB.
    Rgb(PyReadonlyArray3<'py, u8>),
    /// An `(H, W)` uint8 array, grey.
    Grey(PyReadonlyArray2<'py, u8>),
    /// An image file (str or os.PathLike).
    Path(PathBuf),
}

/// `obj` as an image (`what` names it in messages): an `(H, W, 3)` or `(H, W)` uint8 array, or a
/// path.
pub fn image_arg<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<ImageArg<'py>> {
    let borrow = |e: numpy::BorrowError| Error::value(format!("{what}: {e}"));
    if let Ok(a) = obj.cast::<PyArray3<u8>>() {
        let shape = a.shape();
        if shape[2] != 3 {
            return Err(Error::value(format!(
                "{what}: expected (H, W, 3) RGB or (H, W) grey uint8, got shape {}",
                shape_text(shape)
            ))
            .into());
        }
        refuse_broadcast(a.as_untyped(), what)?;
        return Ok(ImageArg::Rgb(a.try_readonly().map_err(borrow)?));
    }
    if let Ok(a) = obj.cast::<PyArray2<u8>>() {
        refuse_broadcast(a.as_untyped(), what)?;
        return Ok(ImageArg::Grey(a.try_readonly().map_err(borrow)?));
    }
    if obj.cast::<PyUntypedArray>().is_ok() {
        return Err(Error::value(format!(
            "{what}: expected (H, W, 3) RGB or (H, W) grey uint8, got {}",
            describe_object(obj)
        ))
        .into());
    }
    obj.extract::<PathBuf>().map(ImageArg::Path).map_err(|_| {
        Error::value(format!(
            "{what}: expected a uint8 array or a path, got {}",
            describe_object(obj)
        ))
        .into()
    })
}

/// Every image of `images` (any iterable), checked; the i-th named `image i`.
pub fn image_args<'py>(images: &Bound<'py, PyAny>) -> PyResult<Vec<ImageArg<'py>>> {
    images
        .try_iter()
        .map_err(|_| {
            Error::value(format!(
                "images: expected a sequence of arrays or paths, got {}",
                describe_object(images)
            ))
        })?
        .enumerate()
        .map(|(i, obj)| image_arg(&obj?, &format!("image {i}")))
        .collect()
}

/// An image as the GIL-free part of a call sees it.
pub enum Source<'a> {
    /// Pixels, RGB.
    Rgb(ArrayView3<'a, u8>),
    /// Pixels, grey.
    Grey(ArrayView2<'a, u8>),
    /// A file, decoded when described.
    Path(&'a Path),
}

/// The GIL-free views of `args`.
pub fn sources<'a>(args: &'a [ImageArg<'_>]) -> Vec<Source<'a>> {
    args.iter()
        .map(|a| match a {
            ImageArg::Rgb(a) => Source::Rgb(a.as_array()),
            ImageArg::Grey(a) => Source::Grey(a.as_array()),
            ImageArg::Path(p) => Source::Path(p),
        })
        .collect()
}

/// The pixels in C order: the array's own memory when it is contiguous, else a gathered copy.
fn pixels<D: ndarray::Dimension>(view: &ndarray::ArrayView<'_, u8, D>) -> Vec<u8> {
    match view.as_slice() {
        Some(s) => s.to_vec(),
        None => view.iter().copied().collect(),
    }
}

/// The image's side lengths as the `image` crate takes them.
fn sides(what: &str, h: usize, w: usize) -> Result<(u32, u32)> {
    match (u32::try_from(w), u32::try_from(h)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(Error::value(format!(
            "{what}: {h}x{w} pixels, an image needs at least one pixel and sides below 2^32"
        ))),
    }
}

impl Source<'_> {
    /// The decoded image (`what` names it in messages): one copy of an array's pixels (the
    /// `image` crate owns its buffer), or the file decoded as `vpr` decodes it.
    pub fn load(&self, what: &str) -> Result<DynamicImage> {
        let mismatch = || Error::value(format!("{what}: pixels do not fit its shape"));
        match self {
            Source::Rgb(v) => {
                let (h, w, _) = v.dim();
                let (w, h) = sides(what, h, w)?;
                RgbImage::from_raw(w, h, pixels(v))
                    .map(DynamicImage::ImageRgb8)
                    .ok_or_else(mismatch)
            }
            Source::Grey(v) => {
                let (h, w) = v.dim();
                let (w, h) = sides(what, h, w)?;
                GrayImage::from_raw(w, h, pixels(v))
                    .map(DynamicImage::ImageLuma8)
                    .ok_or_else(mismatch)
            }
            Source::Path(p) => Ok(vpr_data::dataset::load_image(p)?),
        }
    }
}

/// Ground truth as given (`what` names it in messages): a file (VPR-Bench's pickled `.npy` or
/// the CSV) or, per query, the indices of its correct references (VPR-Bench's `-1` for none).
pub fn ground_truth(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<GroundTruth> {
    if let Ok(path) = obj.extract::<PathBuf>() {
        return Ok(GroundTruth::read(&path).map_err(Error::from)?);
    }
    let rows: Vec<Vec<i64>> = obj.extract().map_err(|_| {
        Error::value(format!(
            "{what}: expected a file, or per query a sequence of reference indices, got {}",
            describe_object(obj)
        ))
    })?;
    let pairs = (0i64..).zip(rows).collect();
    Ok(GroundTruth::from_pairs(Path::new(what), pairs).map_err(Error::from)?)
}
