//! One lifecycle for learned state, as linfa has it: a checked spec's `fit` on training images
//! returns the fitted technique, which is immutable from then on
//! ([`DenseVladSpec::fit`](crate::densevlad::DenseVladSpec::fit),
//! [`LazyOnnx::fit`](crate::onnx::LazyOnnx::fit)).
//!
//! The caller provides the [`Training`]: the images (its IO), a place that keeps what was
//! learned between runs (an artifact store, or nothing), and where progress goes. A fit asks
//! for each part it learns (a [`Learned`] part with everything that determines it besides the
//! images) and computes it only when the caller has not kept it.

use image::DynamicImage;
use ndarray::{Array1, Array2, s};
use serde_json::Value;

use crate::DescriptorError;
use crate::vlad::PcaWhitening;

/// Bumped whenever the way learned state is computed from the same inputs changes; part of
/// every [`Learned`] part's identity.
pub const VERSION: u32 = 1;

/// A part of a technique's learned state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Learned {
    /// A vocabulary of local features (its centres, one per row).
    Vocabulary,
    /// A PCA-whitening (as [`stack_whitening`] keeps it).
    Whitening,
}

impl Learned {
    /// A short name for keys: `vocabulary`, `pca`.
    pub fn key(self) -> &'static str {
        match self {
            Learned::Vocabulary => "vocabulary",
            Learned::Whitening => "pca",
        }
    }

    /// What it is, for messages: `vocabulary`, `pca-whitening`.
    pub fn what(self) -> &'static str {
        match self {
            Learned::Vocabulary => "vocabulary",
            Learned::Whitening => "pca-whitening",
        }
    }
}

/// A counter of one stage's steps, advanced from any thread.
pub trait Progress: Send + Sync {
    /// One more step is done.
    fn inc(&self);
    /// The stage is over.
    fn finish(&self);
}

/// What a technique learns from: the caller's training images, its keeping of learned state
/// and its progress display.
pub trait Training: Sync {
    /// The caller's error, which a fit's own errors convert into.
    type Error: From<DescriptorError> + Send;

    /// How many training images there are.
    fn n_images(&self) -> usize;

    /// Decodes training image `i`.
    fn load(&self, i: usize) -> Result<DynamicImage, Self::Error>;

    /// The `part` identified by `identity` (everything that determines it besides the training
    /// images, [`VERSION`] included): what the caller kept of an earlier run, or what `learn`
    /// computes now, then kept.
    fn learned(
        &self,
        part: Learned,
        identity: Value,
        learn: &mut dyn FnMut() -> Result<Array2<f32>, Self::Error>,
    ) -> Result<Array2<f32>, Self::Error>;

    /// A stage of `len` images called `label` (`vocabulary samples`, `pca rows`…) starts.
    fn start(&self, len: usize, label: &str) -> Box<dyn Progress>;

    /// A line worth telling the user: what is learned, from how much.
    fn say(&self, line: &str);
}

/// A whitening as one array, as a store keeps it: the mean, then the projection's rows.
pub fn stack_whitening(p: &PcaWhitening) -> Array2<f32> {
    let mut out = Array2::<f32>::zeros((p.output_dim() + 1, p.input_dim()));
    out.row_mut(0).assign(&p.mean());
    out.slice_mut(s![1.., ..]).assign(&p.projection());
    out
}

/// A fit's whitening, stacked to be kept: `None` (a fit asked for one but gave none) is an
/// error.
pub(crate) fn fitted_whitening(fitted: Option<PcaWhitening>) -> crate::Result<Array2<f32>> {
    let p = fitted.ok_or(DescriptorError::Training {
        what: "pca-whitening",
        reason: "no whitening was fitted".into(),
    })?;
    Ok(stack_whitening(&p))
}

/// The whitening [`stack_whitening`] stacked.
pub fn unstack_whitening(stacked: &Array2<f32>) -> crate::Result<PcaWhitening> {
    if stacked.nrows() < 2 {
        return Err(DescriptorError::Training {
            what: "pca-whitening",
            reason: format!(
                "a stacked whitening has a mean and at least one projection row, not {} rows",
                stacked.nrows()
            ),
        });
    }
    let mean: Array1<f32> = stacked.row(0).to_owned();
    let projection = stacked.slice(s![1.., ..]).to_owned();
    PcaWhitening::new(mean, projection)
}

/// A training set of images in memory that keeps nothing between runs: for fitting a technique
/// outside a project (tests, examples, notebooks).
pub struct InMemory<'a> {
    images: &'a [DynamicImage],
}

impl<'a> InMemory<'a> {
    /// Trains on `images`.
    pub fn new(images: &'a [DynamicImage]) -> Self {
        InMemory { images }
    }
}

/// Progress that is not shown: [`InMemory`]'s, and any caller's without a display.
pub struct NoProgress;

impl Progress for NoProgress {
    fn inc(&self) {}
    fn finish(&self) {}
}

impl Training for InMemory<'_> {
    type Error = DescriptorError;

    fn n_images(&self) -> usize {
        self.images.len()
    }

    fn load(&self, i: usize) -> Result<DynamicImage, DescriptorError> {
        Ok(self.images[i].clone())
    }

    fn learned(
        &self,
        _part: Learned,
        _identity: Value,
        learn: &mut dyn FnMut() -> Result<Array2<f32>, DescriptorError>,
    ) -> Result<Array2<f32>, DescriptorError> {
        learn()
    }

    fn start(&self, _len: usize, _label: &str) -> Box<dyn Progress> {
        Box::new(NoProgress)
    }

    fn say(&self, _line: &str) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_whitening_survives_stacking() {
        let rows = Array2::from_shape_fn((12, 5), |(i, j)| ((i * 7 + j * 3) % 11) as f32);
        let p = PcaWhitening::fit(rows.view(), 3).unwrap();
        let back = unstack_whitening(&stack_whitening(&p)).unwrap();
        assert_eq!(back.mean(), p.mean());
        assert_eq!(back.projection(), p.projection());
    }

    #[test]
    fn a_stack_without_projection_rows_is_refused() {
        let e = unstack_whitening(&Array2::zeros((1, 4))).unwrap_err();
        assert!(e.to_string().contains("not 1 rows"), "{e}");
    }
}
