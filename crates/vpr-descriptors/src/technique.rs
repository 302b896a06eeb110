//! The technique abstraction: describe an image into a fixed-length f32 row, and score query
//! rows against reference rows with the technique's own matching.
//!
//! Techniques do no file IO: they receive decoded images and descriptor matrices, so that the
//! pipeline decides where images come from and where descriptors are cached.

use image::DynamicImage;
use ndarray::{Array2, ArrayView2, ArrayViewMut1, ArrayViewMut2};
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

    /// The query×reference similarity matrix (higher = more similar) of descriptor rows, once
    /// both are checked to have [`dim`](Self::dim) columns. A technique gives its matching as
    /// [`score_rows`](Self::score_rows) and keeps this check.
    fn similarity(
        &self,
        queries: ArrayView2<'_, f32>,
        refs: ArrayView2<'_, f32>,
    ) -> Result<Array2<f32>> {
        check_dims(self.kind(), queries, refs, self.dim())?;
        self.score_rows(queries, refs)
    }

    /// The similarity of every query row with every reference row, both already of
    /// [`dim`](Self::dim) columns: by default their cosine, one matrix product.
    fn score_rows(
        &self,
        queries: ArrayView2<'_, f32>,
        refs: ArrayView2<'_, f32>,
    ) -> Result<Array2<f32>> {
        crate::matching::cosine_similarity(self.kind(), queries, refs)
    }

    /// Describes one image into a new row.
    fn describe(&self, image: &DynamicImage) -> Result<Vec<f32>> {
        let mut row = ndarray::Array1::zeros(self.dim());
        self.describe_into(image, row.view_mut())?;
        Ok(row.to_vec())
    }

    /// The length of a first-stage row, for a technique whose last step is better run over
    /// many images at once (a projection: one matrix product instead of a matrix–vector
    /// product per image, which reads the whole matrix each time); `None` (the default) for
    /// one stage. The default [`describe_rows`](Self::describe_rows), which [`describe_all`] and
    /// [`describe_blocks`] use, then describes
    /// [`describe_stage_into`](Self::describe_stage_into) per image and
    /// [`finish_rows`](Self::finish_rows) per block; the rows equal
    /// [`describe_into`](Self::describe_into)'s up to rounding.
    fn stage_dim(&self) -> Option<usize> {
        None
    }

    /// The first stage of one image's description into `out` (of length
    /// [`stage_dim`](Self::stage_dim)); by default the whole description.
    fn describe_stage_into(&self, image: &DynamicImage, out: ArrayViewMut1<'_, f32>) -> Result<()> {
        self.describe_into(image, out)
    }

    /// The last stage of many first-stage rows at once, into `out` (rows × [`dim`](Self::dim));
    /// by default a copy.
    fn finish_rows(
        &self,
        rows: ArrayView2<'_, f32>,
        mut out: ArrayViewMut2<'_, f32>,
    ) -> Result<()> {
        out.assign(&rows);
        Ok(())
    }

    /// Describes images `start..start + out.nrows()` into `out` (rows × [`dim`](Self::dim)),
    /// `load(i)` decoding image `i` and `tick` called once per image: how [`describe_all`] and
    /// [`describe_blocks`] describe many images. By default the images are described in
    /// parallel, each alone (a two-stage technique finishing its rows in blocks); a technique
    /// that runs best on batches of images (a network) describes them so instead.
    fn describe_rows(
        &self,
        start: usize,
        out: ArrayViewMut2<'_, f32>,
        load: &LoadImage<'_>,
        tick: &(dyn Fn() + Sync),
    ) -> Result<()> {
        describe_into_rows(self, start, out, load, tick)
    }

    /// The ONNX technique this is, so that techniques reading one network are described in one
    /// pass of it ([`describe_all_together`], [`describe_together`]); `None` for every other
    /// kind.
    #[cfg(feature = "onnx")]
    fn as_onnx(&self) -> Option<&crate::onnx::OnnxTechnique> {
        None
    }
}

/// Decodes image `i` of the images being described: the caller's IO. An error the caller's
/// own type carries reaches [`describe_all`]'s caller unchanged (see [`DescriptorError::Load`]).
pub type LoadImage<'a> = dyn Fn(usize) -> Result<DynamicImage> + Sync + 'a;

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

    #[cfg(feature = "onnx")]
    fn as_onnx(&self) -> Option<&crate::onnx::OnnxTechnique> {
        (**self).as_onnx()
    }

    fn score_rows(
        &self,
        queries: ArrayView2<'_, f32>,
        refs: ArrayView2<'_, f32>,
    ) -> Result<Array2<f32>> {
        (**self).score_rows(queries, refs)
    }

    fn stage_dim(&self) -> Option<usize> {
        (**self).stage_dim()
    }

    fn describe_stage_into(&self, image: &DynamicImage, out: ArrayViewMut1<'_, f32>) -> Result<()> {
        (**self).describe_stage_into(image, out)
    }

    fn finish_rows(&self, rows: ArrayView2<'_, f32>, out: ArrayViewMut2<'_, f32>) -> Result<()> {
        (**self).finish_rows(rows, out)
    }

    fn describe_rows(
        &self,
        start: usize,
        out: ArrayViewMut2<'_, f32>,
        load: &LoadImage<'_>,
        tick: &(dyn Fn() + Sync),
    ) -> Result<()> {
        (**self).describe_rows(start, out, load, tick)
    }
}

/// Images described together when a technique has two stages: the first-stage rows of a
/// block (64 × 16,384 values for DenseVLAD, 4 MiB) then go through one matrix product.
const STAGE_BLOCK: usize = 64;

/// [`Technique::describe_rows`]' default: images `start..start + out.nrows()` into `out`, in
/// parallel, through the technique's two stages when it has them.
fn describe_into_rows<T: Technique + ?Sized>(
    technique: &T,
    start: usize,
    mut out: ArrayViewMut2<'_, f32>,
    load: &LoadImage<'_>,
    tick: &(dyn Fn() + Sync),
) -> Result<()> {
    let one = |(i, row): (usize, ArrayViewMut1<'_, f32>), first: bool| {
        let image = load(start + i)?;
        if first {
            technique.describe_stage_into(&image, row)?;
        } else {
            technique.describe_into(&image, row)?;
        }
        tick();
        Ok(())
    };
    let Some(stage) = technique.stage_dim() else {
        return out
            .outer_iter_mut()
            .into_par_iter()
            .enumerate()
            .try_for_each(|r| one(r, false));
    };
    let n = out.nrows();
    let mut rows = Array2::<f32>::zeros((STAGE_BLOCK.min(n), stage));
    let mut at = 0;
    while at < n {
        let len = STAGE_BLOCK.min(n - at);
        let mut part = rows.slice_mut(ndarray::s![..len, ..]);
        part.outer_iter_mut()
            .into_par_iter()
            .enumerate()
            .try_for_each(|(i, row)| one((at + i, row), true))?;
        technique.finish_rows(
            rows.slice(ndarray::s![..len, ..]),
            out.slice_mut(ndarray::s![at..at + len, ..]),
        )?;
        at += len;
    }
    Ok(())
}

/// The longest image side any technique works at (thumbnails, working resolutions, network
/// inputs): 4096 pixels, so one working image is at most 16 M pixels.
pub const MAX_SIDE: u32 = 4096;

/// The most training descriptors or features a learned technique may ask for (16 M rows).
pub const MAX_TRAINING_ROWS: usize = 1 << 24;

/// A zeroed `rows × cols` matrix, or an error where its size overflows or the allocation fails
/// (a clear error instead of an abort, for sizes that come from user data).
pub fn zeros(technique: &'static str, rows: usize, cols: usize) -> Result<Array2<f32>> {
    let too_large = || DescriptorError::TooLarge {
        technique,
        rows,
        cols,
    };
    let len = rows.checked_mul(cols).ok_or_else(too_large)?;
    let mut data = Vec::new();
    data.try_reserve_exact(len).map_err(|_| too_large())?;
    data.resize(len, 0.0);
    Array2::from_shape_vec((rows, cols), data).map_err(|_| too_large())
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
    let mut out = zeros(technique.kind(), n, technique.dim())?;
    with_callers_errors(&load, |load| {
        technique.describe_rows(0, out.view_mut(), load, tick)
    })?;
    Ok(out)
}

/// The techniques of `techniques` that are described together, by index: those reading one
/// ONNX network form a group (in their order), every other technique is a group of its own.
fn pass_groups(techniques: &[&dyn Technique]) -> Vec<Vec<usize>> {
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for (i, &t) in techniques.iter().enumerate() {
        match network_group(&mut groups, techniques, t) {
            Some(group) => group.push(i),
            None => groups.push(vec![i]),
        }
    }
    groups
}

/// The group among `groups` (indices into `techniques`) whose techniques read the network `t`
/// reads.
fn network_group<'g>(
    groups: &'g mut [Vec<usize>],
    techniques: &[&dyn Technique],
    t: &dyn Technique,
) -> Option<&'g mut Vec<usize>> {
    groups
        .iter_mut()
        .find(|g| share_a_pass(techniques[g[0]], t))
}

/// How many passes [`describe_all_together`] makes over the images for `techniques` (so
/// many ticks per image): one per network they share, one per other technique.
pub fn count_passes(techniques: &[&dyn Technique]) -> usize {
    pass_groups(techniques).len()
}

/// The ONNX techniques of a group of [`pass_groups`] when it has more than one.
#[cfg(feature = "onnx")]
fn shared_pass<'a>(
    techniques: &[&'a dyn Technique],
    group: &[usize],
) -> Option<Vec<&'a crate::onnx::OnnxTechnique>> {
    if group.len() < 2 {
        return None;
    }
    group.iter().map(|&i| techniques[i].as_onnx()).collect()
}

/// Whether one pass of a network describes both `a` and `b` (ONNX techniques sharing it, see
/// [`crate::onnx::share_networks`]); `false` for every other pair.
#[cfg(feature = "onnx")]
pub fn share_a_pass(a: &dyn Technique, b: &dyn Technique) -> bool {
    match (a.as_onnx(), b.as_onnx()) {
        (Some(a), Some(b)) => a.shares_network_with(b),
        _ => false,
    }
}

/// Without ONNX Runtime no two techniques share a pass.
#[cfg(not(feature = "onnx"))]
pub fn share_a_pass(_a: &dyn Technique, _b: &dyn Technique) -> bool {
    false
}

/// Describes `n` images with several techniques, a matrix each in `techniques`' order, as
/// [`describe_all`] would one at a time; but techniques that read one ONNX network run it once
/// per batch ([`crate::onnx::describe_together`]), with the same rows bit for bit. `tick` is
/// called once per image and pass.
pub fn describe_all_together<E>(
    techniques: &[&dyn Technique],
    n: usize,
    load: impl Fn(usize) -> std::result::Result<DynamicImage, E> + Sync,
    tick: &(dyn Fn() + Sync),
) -> std::result::Result<Vec<Array2<f32>>, E>
where
    E: From<DescriptorError> + Send,
{
    let mut out: Vec<Option<Array2<f32>>> = vec![None; techniques.len()];
    for group in pass_groups(techniques) {
        #[cfg(feature = "onnx")]
        if let Some(shared) = shared_pass(techniques, &group) {
            let rows = crate::onnx::describe_together(&shared, n, &load, tick)?;
            for (&i, rows) in group.iter().zip(rows) {
                out[i] = Some(rows);
            }
            continue;
        }
        for &i in &group {
            out[i] = Some(describe_all(techniques[i], n, &load, tick)?);
        }
    }
    Ok(out.into_iter().flatten().collect())
}

/// Describes one image with several techniques, a row each in `techniques`' order, as
/// [`Technique::describe`] would one at a time; techniques that read one ONNX network run it
/// once ([`crate::onnx::describe_image_together`]).
pub fn describe_together(
    techniques: &[&dyn Technique],
    image: &DynamicImage,
) -> Result<Vec<Vec<f32>>> {
    let mut out: Vec<Vec<f32>> = vec![Vec::new(); techniques.len()];
    for group in pass_groups(techniques) {
        #[cfg(feature = "onnx")]
        if let Some(shared) = shared_pass(techniques, &group) {
            let rows = crate::onnx::describe_image_together(&shared, image)?;
            for (&i, row) in group.iter().zip(rows) {
                out[i] = row;
            }
            continue;
        }
        for &i in &group {
            out[i] = techniques[i].describe(image)?;
        }
    }
    Ok(out)
}

/// Runs `describe` with `load` seen as a [`LoadImage`]: an error of the caller's type `E` that
/// `load` returns is kept aside and returned in place of the [`DescriptorError::Load`] that
/// stopped the describing, so the caller's errors come back as they were.
fn with_callers_errors<E>(
    load: &(impl Fn(usize) -> std::result::Result<DynamicImage, E> + Sync),
    describe: impl FnOnce(&LoadImage<'_>) -> Result<()>,
) -> std::result::Result<(), E>
where
    E: From<DescriptorError> + Send,
{
    let caller = std::sync::Mutex::new(None);
    let dyn_load = |i: usize| {
        load(i).map_err(|e| {
            let mut first = caller.lock().unwrap_or_else(|p| p.into_inner());
            first.get_or_insert(e);
            DescriptorError::Load { index: i }
        })
    };
    match describe(&dyn_load) {
        Ok(()) => Ok(()),
        Err(e) => {
            let kept = caller.into_inner().unwrap_or_else(|p| p.into_inner());
            Err(match (e, kept) {
                (DescriptorError::Load { .. }, Some(kept)) => kept,
                (e, _) => e.into(),
            })
        }
    }
}

/// Describes `n` images `block` at a time, each block in parallel, handing every block's rows
/// to `sink(start, rows)` in order (images `start..start + rows.nrows()`): peak memory is one
/// block of images and descriptors whatever `n` is, so a sink that writes the rows out (a
/// `.npy` file, a database) streams any number of images. The rows equal [`describe_all`]'s.
pub fn describe_blocks<E>(
    technique: &dyn Technique,
    n: usize,
    block: usize,
    load: impl Fn(usize) -> std::result::Result<DynamicImage, E> + Sync,
    tick: &(dyn Fn() + Sync),
    mut sink: impl FnMut(usize, ArrayView2<'_, f32>) -> std::result::Result<(), E>,
) -> std::result::Result<(), E>
where
    E: From<DescriptorError> + Send,
{
    let block = block.max(1);
    let mut rows = Array2::<f32>::zeros((block.min(n), technique.dim()));
    let mut start = 0;
    while start < n {
        let len = block.min(n - start);
        let part = rows.slice_mut(ndarray::s![..len, ..]);
        with_callers_errors(&load, |load| {
            technique.describe_rows(start, part, load, tick)
        })?;
        sink(start, rows.slice(ndarray::s![..len, ..]))?;
        start += len;
    }
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrices_too_large_to_allocate_are_an_error() {
        assert_eq!(zeros("sad", 2, 3).unwrap().dim(), (2, 3));
        for (rows, cols) in [(usize::MAX, 2), (1 << 40, 1 << 20)] {
            assert_eq!(
                zeros("sad", rows, cols).unwrap_err(),
                DescriptorError::TooLarge {
                    technique: "sad",
                    rows,
                    cols
                }
            );
        }
    }
    use crate::sad::SadParams;
    use image::{GrayImage, Luma};

    fn image(i: usize) -> DynamicImage {
        let i = i as u32;
        DynamicImage::ImageLuma8(GrayImage::from_fn(24, 16, |x, y| {
            Luma([((x * 7 + y * 13 + i * 31) % 251) as u8])
        }))
    }

    /// The caller's error type, as a pipeline's image-reading error would be.
    #[derive(Debug, PartialEq)]
    enum CallersError {
        Unreadable(usize),
        Descriptor(String),
    }

    impl From<DescriptorError> for CallersError {
        fn from(e: DescriptorError) -> Self {
            CallersError::Descriptor(e.to_string())
        }
    }

    #[test]
    fn a_failed_load_comes_back_as_the_callers_own_error() {
        let t = SadParams {
            width: 16,
            height: 8,
            patch: 4,
        }
        .validate()
        .unwrap();
        let load = |i: usize| {
            if i == 5 {
                Err(CallersError::Unreadable(i))
            } else {
                Ok(image(i))
            }
        };
        assert_eq!(
            describe_all(&t, 9, load, &|| {}).unwrap_err(),
            CallersError::Unreadable(5)
        );
        let e = describe_blocks(&t, 9, 4, load, &|| {}, |_, _| Ok(())).unwrap_err();
        assert_eq!(e, CallersError::Unreadable(5));
        // The technique's own errors still arrive, converted.
        let tiny = |_: usize| Ok::<_, CallersError>(DynamicImage::new_luma8(0, 0));
        assert!(matches!(
            describe_all(&t, 2, tiny, &|| {}).unwrap_err(),
            CallersError::Descriptor(_)
        ));
    }

    #[test]
    fn blocks_give_describe_alls_rows_in_order_for_any_block_size() {
        let t = SadParams {
            width: 16,
            height: 8,
            patch: 4,
        }
        .validate()
        .unwrap();
        let n = 11;
        let load = |i: usize| Ok::<_, DescriptorError>(image(i));
        let whole = describe_all(&t, n, load, &|| {}).unwrap();
        for block in [0, 1, 3, 11, 40] {
            let mut got = Array2::<f32>::zeros((0, t.dim()));
            let mut starts = Vec::new();
            describe_blocks(&t, n, block, load, &|| {}, |start, rows| {
                starts.push(start);
                got.append(ndarray::Axis(0), rows).unwrap();
                Ok(())
            })
            .unwrap();
            assert_eq!(got, whole, "block {block}");
            let step = block.clamp(1, n);
            assert_eq!(starts, (0..n).step_by(step).collect::<Vec<_>>());
        }
        // A failing sink stops the stream with its error.
        let mut calls = 0;
        let err = describe_blocks(&t, n, 4, load, &|| {}, |_, _| {
            calls += 1;
            Err(DescriptorError::Training {
                what: "sink",
                reason: "full".into(),
            })
        })
        .unwrap_err();
        assert_eq!((calls, err.to_string()), (1, "sink: full".to_owned()));
    }
}
