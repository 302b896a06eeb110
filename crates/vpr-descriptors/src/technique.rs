//! The technique abstraction: describe an image into a fixed-length f32 row, and score query
//! rows against reference rows with the technique's own matching.
//!
//! Techniques do no file IO: they receive decoded images and descriptor matrices, so that the
//! pipeline decides where images come from and where descriptors are cached.

use image::DynamicImage;
use ndarray::{Array2, ArrayView2, ArrayViewMut1};
use rayon::prelude::*;
use serde_json::Value;

use crate::{DescriptorError, Result};

/// A place-recognition technique.
pub trait Technique: Send + Sync {
    /// The technique's kind name (`hog`, `cohog`, `sad`…).
    fn kind(&self) -> &'static str;

    /// Length of one image's descriptor row.
    fn dim(&self) -> usize;

    /// Everything that determines the descriptors: validated parameters and a code version
    /// that changes whenever the output would. Used as part of artifact keys.
    fn fingerprint(&self) -> Value;

    /// Describes one image into `out` (of length [`dim`](Self::dim)).
    fn describe_into(&self, image: &DynamicImage, out: ArrayViewMut1<'_, f32>) -> Result<()>;

    /// The query×reference similarity matrix (higher = more similar) of descriptor rows.
    fn similarity(
        &self,
        queries: ArrayView2<'_, f32>,
        refs: ArrayView2<'_, f32>,
    ) -> Result<Array2<f32>>;

    /// Describes one image into a new row.
    fn describe(&self, image: &DynamicImage) -> Result<Vec<f32>> {
        let mut row = ndarray::Array1::zeros(self.dim());
        self.describe_into(image, row.view_mut())?;
        Ok(row.to_vec())
    }
}

/// A shared technique is the technique (so one loaded with large learned state can be handed
/// out many times).
impl<T: Technique + ?Sized> Technique for std::sync::Arc<T> {
    fn kind(&self) -> &'static str {
        (**self).kind()
    }

    fn dim(&self) -> usize {
        (**self).dim()
    }

    fn fingerprint(&self) -> Value {
        (**self).fingerprint()
    }

    fn describe_into(&self, image: &DynamicImage, out: ArrayViewMut1<'_, f32>) -> Result<()> {
        (**self).describe_into(image, out)
    }

    fn similarity(
        &self,
        queries: ArrayView2<'_, f32>,
        refs: ArrayView2<'_, f32>,
    ) -> Result<Array2<f32>> {
        (**self).similarity(queries, refs)
    }
}

/// Describes `n` images in parallel into an `n × dim` matrix; `load(i)` decodes image `i` (the
/// caller's IO) and `tick` is called once per image, for progress.
pub fn describe_all<E>(
    technique: &dyn Technique,
    n: usize,
    load: impl Fn(usize) -> std::result::Result<DynamicImage, E> + Sync,
    tick: &(dyn Fn() + Sync),
) -> std::result::Result<Array2<f32>, E>
where
    E: From<DescriptorError> + Send,
{
    let mut out = Array2::<f32>::zeros((n, technique.dim()));
    out.outer_iter_mut()
        .into_par_iter()
        .enumerate()
        .try_for_each(|(i, row)| -> std::result::Result<(), E> {
            let image = load(i)?;
            technique.describe_into(&image, row)?;
            tick();
            Ok(())
        })?;
    Ok(out)
}

/// Checks that descriptor rows have the technique's length.
pub fn check_dim(
    technique: &'static str,
    rows: ArrayView2<'_, f32>,
    expected: usize,
) -> Result<()> {
    if rows.ncols() != expected {
        return Err(DescriptorError::Dim {
            technique,
            found: rows.ncols(),
            expected,
        });
    }
    Ok(())
}

/// Checks that query and reference rows both have the technique's length.
pub fn check_dims(
    technique: &'static str,
    queries: ArrayView2<'_, f32>,
    refs: ArrayView2<'_, f32>,
    expected: usize,
) -> Result<()> {
    check_dim(technique, queries, expected)?;
    check_dim(technique, refs, expected)
}
