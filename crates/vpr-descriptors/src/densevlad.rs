//! DenseVLAD (Torii, Arandjelović, Sivic, Okutomi & Pajdla, "24/7 place recognition by view
//! synthesis", CVPR 2015): RootSIFT sampled densely at four scales, VLAD against a learned
//! vocabulary, intra-normalised, signed square root, L2, PCA-whitened, cosine matching.
//!
//! Per image: the 8-bit luma, resized (bilinear) so that its longer side is `longer_side`
//! (aspect kept; 0 keeps the size), scaled to 0..=1; [`dsift::phow`] at bin sizes `sizes`
//! (4, 6, 8, 10), step `step` (2), smoothing σ = size/`magnif` (6), window 1.5 bins;
//! descriptors below `contrast_threshold` (0.005) are dropped, the rest made RootSIFT (L1,
//! then the square root of every value: Arandjelović & Zisserman 2012). VLAD with `words`
//! (128) words, hard assignment, intra-normalisation, signed square root, L2
//! ([`vlad::vlad`]); then PCA-whitening to `pca_dims` (4096, or fewer: at most the training
//! images less one) and L2 again. A flat image has no descriptor above the contrast threshold
//! and gives the zero VLAD vector (its whitened image normalised; never NaN).
//!
//! The vocabulary (k-means++ seeded by `seed`, `kmeans_iterations` Lloyd iterations, on at most
//! `training_descriptors` RootSIFT descriptors sampled evenly over the training images) and
//! the PCA are learned from training images by [`DenseVladSpec::fit`], which returns the
//! fitted [`DenseVlad`] (the caller's [`Training`] loads the images and may keep what was
//! learned); [`DenseVladSpec`]'s other methods are its steps. This module does no file IO.

use image::DynamicImage;
use image::imageops::FilterType;
use ndarray::{Array1, Array2, ArrayView2, ArrayViewMut1, ArrayViewMut2, Axis, concatenate, s};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::dsift::{self, GreyImage, PhowOptions};
use crate::kmeans::KMeansOptions;
use crate::learn::{self, Learned, Training, unstack_whitening};
use crate::technique::{MAX_SIDE, MAX_TRAINING_ROWS, Technique};
use crate::vlad::{self, HardVlad, PcaWhitening, Vocabulary};
use crate::{DescriptorError, Result};

/// Bumped whenever DenseVLAD's output for the same parameters and learned state changes.
const VERSION: u32 = 2;

/// The technique kind.
const KIND: &str = "densevlad";

/// DenseVLAD parameters as written in a manifest, not yet checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DenseVladParams {
    /// The longer side of the working image in pixels, aspect kept (0: the image's own size).
    pub longer_side: u32,
    /// SIFT spatial bin sizes in pixels, one dense pass each.
    pub sizes: Vec<u32>,
    /// Grid step in pixels.
    pub step: u32,
    /// Bin size over the smoothing σ (`vl_phow`'s `magnif`).
    pub magnif: f64,
    /// σ of the SIFT window in bins (`vl_phow`'s `WindowSize`).
    pub window_size: f32,
    /// Descriptors of lower contrast (frame norm, image in 0..=1) are dropped.
    pub contrast_threshold: f32,
    /// Visual words.
    pub words: usize,
    /// PCA-whitened dimensions (0: no PCA); at most the training images less one are kept.
    pub pca_dims: usize,
    /// Lloyd iterations of the vocabulary's k-means.
    pub kmeans_iterations: usize,
    /// Seed of the k-means++ initialisation.
    pub seed: u64,
    /// Most RootSIFT descriptors the vocabulary is learned from.
    pub training_descriptors: usize,
}

impl Default for DenseVladParams {
    fn default() -> Self {
        DenseVladParams {
            longer_side: 640,
            sizes: vec![4, 6, 8, 10],
            step: 2,
            magnif: 6.0,
            window_size: 1.5,
            contrast_threshold: 0.005,
            words: 128,
            pca_dims: 4096,
            kmeans_iterations: 50,
            seed: 0,
            training_descriptors: 100_000,
        }
    }
}

/// Checked DenseVLAD parameters: what describes local features and learns the state.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseVladSpec {
    params: DenseVladParams,
    phow: PhowOptions,
}

fn param(param: &str, reason: impl Into<String>) -> DescriptorError {
    DescriptorError::Param {
        technique: KIND,
        param: param.into(),
        reason: reason.into(),
    }
}

impl DenseVladParams {
    /// What DenseVLAD learns from training images: its vocabulary, and a whitening when
    /// `pca_dims > 0`.
    pub fn learns(&self) -> crate::spec::Learns {
        crate::spec::Learns {
            vocabulary: true,
            whitening: self.pca_dims > 0,
        }
    }

    /// Checks the parameters.
    pub fn validate(self) -> Result<DenseVladSpec> {
        if self.longer_side > MAX_SIDE {
            return Err(param("longer_side", format!("at most {MAX_SIDE}")));
        }
        if self.sizes.is_empty() || self.sizes.iter().any(|&s| s == 0 || s > 64) {
            return Err(param("sizes", "one or more bin sizes in 1..=64"));
        }
        if self.step == 0 || self.step > 64 {
            return Err(param("step", "must be in 1..=64"));
        }
        if !(self.magnif.is_finite() && self.magnif > 0.0) {
            return Err(param("magnif", "must be a positive number"));
        }
        if !(self.window_size.is_finite() && self.window_size > 0.0) {
            return Err(param("window_size", "must be a positive number"));
        }
        if !(self.contrast_threshold.is_finite() && self.contrast_threshold >= 0.0) {
            return Err(param("contrast_threshold", "must be a number ≥ 0"));
        }
        if self.words == 0 || self.words > 4096 {
            return Err(param("words", "must be in 1..=4096"));
        }
        if !(1..=10_000).contains(&self.kmeans_iterations) {
            return Err(param("kmeans_iterations", "must be in 1..=10000"));
        }
        if self.training_descriptors > MAX_TRAINING_ROWS {
            return Err(param(
                "training_descriptors",
                format!("at most {MAX_TRAINING_ROWS}"),
            ));
        }
        if self.training_descriptors < self.words {
            return Err(param(
                "training_descriptors",
                format!("must be at least `words` ({})", self.words),
            ));
        }
        let phow = PhowOptions {
            sizes: self.sizes.iter().map(|&s| s as usize).collect(),
            step: self.step as usize,
            magnif: self.magnif,
            window_size: self.window_size,
            contrast_threshold: self.contrast_threshold,
        };
        Ok(DenseVladSpec { params: self, phow })
    }
}

impl DenseVladSpec {
    /// The checked parameters.
    pub fn params(&self) -> &DenseVladParams {
        &self.params
    }

    /// What determines the vocabulary besides the training images.
    pub fn vocabulary_fingerprint(&self) -> Value {
        let p = &self.params;
        json!({
            "kind": KIND, "version": VERSION, "longer_side": p.longer_side, "sizes": p.sizes,
            "step": p.step, "magnif": p.magnif, "window_size": p.window_size,
            "contrast_threshold": p.contrast_threshold, "words": p.words,
            "kmeans_iterations": p.kmeans_iterations, "seed": p.seed,
            "training_descriptors": p.training_descriptors,
        })
    }

    /// The working grey image.
    fn grey(&self, image: &DynamicImage) -> Result<GreyImage> {
        let (w, h) = (image.width(), image.height());
        if w == 0 || h == 0 {
            return Err(DescriptorError::Image {
                technique: KIND,
                width: w,
                height: h,
                reason: "the image is empty".into(),
            });
        }
        let luma = image.to_luma8();
        let side = self.params.longer_side;
        let luma = if side == 0 || w.max(h) == side {
            luma
        } else {
            let scale = f64::from(side) / f64::from(w.max(h));
            let nw = ((f64::from(w) * scale).round() as u32).clamp(1, side);
            let nh = ((f64::from(h) * scale).round() as u32).clamp(1, side);
            image::imageops::resize(&luma, nw, nh, FilterType::Triangle)
        };
        Ok(GreyImage::from_luma(&luma))
    }

    /// The image's RootSIFT descriptors above the contrast threshold (rows of 128), every
    /// scale's in turn.
    pub fn local_descriptors(&self, image: &DynamicImage) -> Result<Array2<f32>> {
        let mut rows = Vec::new();
        self.for_each_rootsift(image, |fill| {
            let at = rows.len();
            rows.resize(at + dsift::DIM, 0.0);
            if !fill(&mut rows[at..]) {
                rows.truncate(at);
            }
        })?;
        let n = rows.len() / dsift::DIM;
        Ok(Array2::from_shape_vec((n, dsift::DIM), rows).unwrap_or_default())
    }

    /// Hands `place` each RootSIFT descriptor above the contrast threshold, every scale's in
    /// turn, without holding them all: `place(fill)` gives `fill` a slot of 128 values to
    /// write, which it reports kept or not (a descriptor of no mass is not).
    fn for_each_rootsift(
        &self,
        image: &DynamicImage,
        mut place: impl FnMut(&mut dyn FnMut(&mut [f32]) -> bool),
    ) -> Result<()> {
        let grey = self.grey(image)?;
        let threshold = self.phow.contrast_threshold;
        dsift::phow_rows(&grey, &self.phow, |_, frames, descriptors| {
            for (frame, d) in frames
                .iter()
                .zip(descriptors.as_chunks::<{ dsift::DIM }>().0)
            {
                if frame.norm >= threshold {
                    place(&mut |slot| rootsift(d, slot));
                }
            }
        });
        Ok(())
    }

    /// At most `quota` of the image's RootSIFT descriptors, evenly spaced, for the vocabulary.
    pub fn training_sample(&self, image: &DynamicImage, quota: usize) -> Result<Array2<f32>> {
        let all = self.local_descriptors(image)?;
        let n = all.nrows();
        if n <= quota {
            return Ok(all);
        }
        let picks: Vec<usize> = (0..quota).map(|i| i * n / quota).collect();
        Ok(all.select(Axis(0), &picks))
    }

    /// Learns the vocabulary from sampled descriptors (rows).
    pub fn train_vocabulary(&self, samples: ArrayView2<'_, f32>) -> Result<Vocabulary> {
        Vocabulary::train(
            samples,
            &KMeansOptions {
                k: self.params.words,
                max_iterations: self.params.kmeans_iterations,
                seed: self.params.seed,
            },
        )
    }

    /// The VLAD vector before PCA, for learning the PCA. Descriptors stream from dense SIFT
    /// into the aggregate a block at a time.
    pub fn vlad(&self, image: &DynamicImage, vocabulary: &Vocabulary) -> Result<Array1<f32>> {
        let mut out = Array1::<f32>::zeros(vocabulary.vlad_dim());
        self.vlad_into(image, vocabulary, out.view_mut())?;
        Ok(out)
    }

    /// [`vlad`](Self::vlad) into `out` (of the vocabulary's VLAD length).
    pub fn vlad_into(
        &self,
        image: &DynamicImage,
        vocabulary: &Vocabulary,
        out: ArrayViewMut1<'_, f32>,
    ) -> Result<()> {
        let dim_error = |found, expected| DescriptorError::Dim {
            technique: KIND,
            found,
            expected,
        };
        if vocabulary.descriptor_dim() != dsift::DIM {
            return Err(dim_error(vocabulary.descriptor_dim(), dsift::DIM));
        }
        if out.len() != vocabulary.vlad_dim() {
            return Err(dim_error(out.len(), vocabulary.vlad_dim()));
        }
        let mut hard = HardVlad::new(vocabulary);
        self.for_each_rootsift(image, |fill| hard.push_with(fill))?;
        hard.finish(true, out);
        Ok(())
    }

    /// Learns the PCA-whitening from VLAD vectors of training images (rows); `None` when the
    /// parameters ask for none.
    pub fn train_pca(&self, vlads: ArrayView2<'_, f32>) -> Result<Option<PcaWhitening>> {
        if self.params.pca_dims == 0 {
            return Ok(None);
        }
        PcaWhitening::fit(vlads, self.params.pca_dims).map(Some)
    }

    /// Fits DenseVLAD on `training`: the vocabulary, by k-means on a share of every training
    /// image's descriptors (at most `training_descriptors` in all), then, when `pca_dims > 0`,
    /// the whitening of the training images' VLAD vectors. Each part is learned only when
    /// `training` has not kept it.
    pub fn fit<T: Training>(self, training: &T) -> std::result::Result<DenseVlad, T::Error> {
        let n = training.n_images();
        let identity = json!({ "spec": self.vocabulary_fingerprint(), "version": learn::VERSION });
        let centres = training.learned(Learned::Vocabulary, identity, &mut || {
            let all = self.vocabulary_sample(training)?;
            training.say(&format!(
                "learning {} words from {} descriptors of {n} training images",
                self.params.words,
                all.nrows()
            ));
            Ok(self.train_vocabulary(all.view())?.centres().to_owned())
        })?;
        let vocabulary = Vocabulary::new(centres)?;
        let pca = if self.params.learns().whitening {
            let identity = json!({
                "vocabulary": vocabulary.checksum(),
                "pca_dims": self.params.pca_dims,
                "version": learn::VERSION,
            });
            let stacked = training.learned(Learned::Whitening, identity, &mut || {
                let rows = self.training_vlads(training, &vocabulary)?;
                training.say(&format!("learning the pca-whitening of {n} vlad vectors"));
                Ok(learn::fitted_whitening(self.train_pca(rows.view())?)?)
            })?;
            Some(unstack_whitening(&stacked)?)
        } else {
            None
        };
        Ok(DenseVlad::new(self, vocabulary, pca)?)
    }

    /// The vocabulary's training sample: an even share of every training image's descriptors,
    /// capped at `training_descriptors`.
    fn vocabulary_sample<T: Training>(
        &self,
        training: &T,
    ) -> std::result::Result<Array2<f32>, T::Error> {
        let n = training.n_images();
        let quota = self.params.training_descriptors.div_ceil(n.max(1));
        let bar = training.start(n, "vocabulary samples");
        let samples = (0..n)
            .into_par_iter()
            .map(|i| -> std::result::Result<Array2<f32>, T::Error> {
                let s = self.training_sample(&training.load(i)?, quota)?;
                bar.inc();
                Ok(s)
            })
            .collect::<std::result::Result<Vec<_>, _>>()?;
        bar.finish();
        let views: Vec<_> = samples.iter().map(|s| s.view()).collect();
        let all = concatenate(Axis(0), &views).map_err(|e| DescriptorError::Training {
            what: "vocabulary",
            reason: format!("the training images' descriptors do not stack: {e}"),
        })?;
        let cap = self.params.training_descriptors;
        Ok(if all.nrows() > cap {
            all.slice(s![..cap, ..]).to_owned()
        } else {
            all
        })
    }

    /// The VLAD vector of every training image on `vocabulary`: what the whitening is learned
    /// from.
    fn training_vlads<T: Training>(
        &self,
        training: &T,
        vocabulary: &Vocabulary,
    ) -> std::result::Result<Array2<f32>, T::Error> {
        let n = training.n_images();
        let bar = training.start(n, "pca vlad");
        let mut rows = Array2::<f32>::zeros((n, vocabulary.vlad_dim()));
        rows.outer_iter_mut()
            .into_par_iter()
            .enumerate()
            .try_for_each(|(i, mut row)| -> std::result::Result<(), T::Error> {
                row.assign(&self.vlad(&training.load(i)?, vocabulary)?);
                bar.inc();
                Ok(())
            })?;
        bar.finish();
        Ok(rows)
    }
}

/// RootSIFT of a VLFeat descriptor (L1-normalised, then the square root of every value) into
/// `out`; false, leaving `out` as it was, for a descriptor of no mass.
fn rootsift(d: &[f32; dsift::DIM], out: &mut [f32]) -> bool {
    #[inline(always)]
    fn body(d: &[f32; dsift::DIM], out: &mut [f32]) -> bool {
        // Sixteen running sums: a fixed order that vectorises.
        let mut acc = [0f32; 16];
        for c in d.as_chunks::<16>().0 {
            for i in 0..16 {
                acc[i] += c[i];
            }
        }
        let l1: f32 = acc.iter().sum();
        if l1 <= 0.0 {
            return false;
        }
        let inv = 1.0 / l1;
        for (o, &v) in out.iter_mut().zip(d) {
            *o = (v * inv).sqrt();
        }
        true
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        fn wide(d: &[f32; dsift::DIM], out: &mut [f32]) -> bool {
            body(d, out)
        }
        if crate::simd::detected!("avx512f") {
            // SAFETY: the processor has AVX-512F, checked just above.
            #[allow(unsafe_code)]
            return unsafe { wide(d, out) };
        }
    }
    body(d, out)
}

/// DenseVLAD with its learned vocabulary and PCA.
#[derive(Debug, Clone)]
pub struct DenseVlad {
    spec: DenseVladSpec,
    vocabulary: Vocabulary,
    pca: Option<PcaWhitening>,
    /// Computed once: the checksums hash every learned value.
    fingerprint: Value,
}

impl DenseVlad {
    /// The technique from checked parameters and learned state; the vocabulary must have
    /// `words` words of 128 values and the PCA (present exactly when `pca_dims > 0`) must take
    /// VLAD vectors.
    pub fn new(
        spec: DenseVladSpec,
        vocabulary: Vocabulary,
        pca: Option<PcaWhitening>,
    ) -> Result<Self> {
        let fail = |reason: String| DescriptorError::Training {
            what: "densevlad",
            reason,
        };
        if vocabulary.words() != spec.params.words || vocabulary.descriptor_dim() != dsift::DIM {
            return Err(fail(format!(
                "a vocabulary of {} words of {} values, expected {} of {}",
                vocabulary.words(),
                vocabulary.descriptor_dim(),
                spec.params.words,
                dsift::DIM
            )));
        }
        match (&pca, spec.params.pca_dims) {
            (Some(p), d) if d > 0 => {
                if p.input_dim() != vocabulary.vlad_dim() || p.output_dim() > d {
                    return Err(fail(format!(
                        "a {}-to-{} pca for {}-value vlad vectors and at most {d} dimensions",
                        p.input_dim(),
                        p.output_dim(),
                        vocabulary.vlad_dim()
                    )));
                }
            }
            (None, 0) => {}
            (Some(_), _) => return Err(fail("a pca although pca_dims is 0".into())),
            (None, _) => return Err(fail("no pca although pca_dims is positive".into())),
        }
        let fingerprint = json!({
            "kind": KIND,
            "version": VERSION,
            "params": serde_json::to_value(&spec.params).unwrap_or(Value::Null),
            "vocabulary": vocabulary.checksum(),
            "pca": pca.as_ref().map(PcaWhitening::checksum),
        });
        Ok(DenseVlad {
            spec,
            vocabulary,
            pca,
            fingerprint,
        })
    }

    /// The parameters.
    pub fn spec(&self) -> &DenseVladSpec {
        &self.spec
    }

    /// The vocabulary.
    pub fn vocabulary(&self) -> &Vocabulary {
        &self.vocabulary
    }
}

impl Technique for DenseVlad {
    fn kind(&self) -> &'static str {
        KIND
    }

    fn dim(&self) -> usize {
        self.pca
            .as_ref()
            .map_or(self.vocabulary.vlad_dim(), PcaWhitening::output_dim)
    }

    fn fingerprint(&self) -> Value {
        self.fingerprint.clone()
    }

    fn describe_into(&self, image: &DynamicImage, mut out: ArrayViewMut1<'_, f32>) -> Result<()> {
        if out.len() != self.dim() {
            return Err(DescriptorError::Dim {
                technique: KIND,
                found: out.len(),
                expected: self.dim(),
            });
        }
        match &self.pca {
            Some(p) => {
                let v = self.spec.vlad(image, &self.vocabulary)?;
                p.apply(v.view(), out.view_mut());
                vlad::l2_normalise(out);
            }
            None => self.spec.vlad_into(image, &self.vocabulary, out)?,
        }
        Ok(())
    }

    /// With a PCA, the VLAD vector is the first stage and the whitening, one matrix product
    /// per block of images, the second.
    fn stage_dim(&self) -> Option<usize> {
        self.pca.as_ref().map(|_| self.vocabulary.vlad_dim())
    }

    fn describe_stage_into(&self, image: &DynamicImage, out: ArrayViewMut1<'_, f32>) -> Result<()> {
        if self.pca.is_none() {
            return self.describe_into(image, out);
        }
        self.spec.vlad_into(image, &self.vocabulary, out)
    }

    fn finish_rows(
        &self,
        rows: ArrayView2<'_, f32>,
        mut out: ArrayViewMut2<'_, f32>,
    ) -> Result<()> {
        let Some(p) = &self.pca else {
            out.assign(&rows);
            return Ok(());
        };
        if rows.ncols() != p.input_dim() || out.dim() != (rows.nrows(), p.output_dim()) {
            return Err(DescriptorError::Dim {
                technique: KIND,
                found: rows.ncols(),
                expected: p.input_dim(),
            });
        }
        out.assign(&p.apply_rows(rows));
        for row in out.outer_iter_mut() {
            vlad::l2_normalise(row);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, Luma};

    fn textured(w: u32, h: u32, seed: u32) -> DynamicImage {
        DynamicImage::ImageLuma8(GrayImage::from_fn(w, h, |x, y| {
            let v = (x * 7 + y * 13 + seed * 31) % 97 + ((x / 5 + y / 3 + seed) % 4) * 40;
            Luma([(v % 256) as u8])
        }))
    }

    fn small() -> DenseVladSpec {
        DenseVladParams {
            longer_side: 64,
            words: 4,
            pca_dims: 3,
            training_descriptors: 2000,
            ..DenseVladParams::default()
        }
        .validate()
        .unwrap()
    }

    fn trained() -> DenseVlad {
        let spec = small();
        let images: Vec<DynamicImage> = (0..5).map(|s| textured(80, 60, s)).collect();
        let samples: Vec<Array2<f32>> = images
            .iter()
            .map(|i| spec.training_sample(i, 400).unwrap())
            .collect();
        let views: Vec<_> = samples.iter().map(|s| s.view()).collect();
        let all = ndarray::concatenate(Axis(0), &views).unwrap();
        let voc = spec.train_vocabulary(all.view()).unwrap();
        let vlads: Vec<Array1<f32>> = images.iter().map(|i| spec.vlad(i, &voc).unwrap()).collect();
        let rows =
            ndarray::stack(Axis(0), &vlads.iter().map(|v| v.view()).collect::<Vec<_>>()).unwrap();
        let pca = spec.train_pca(rows.view()).unwrap();
        DenseVlad::new(spec, voc, pca).unwrap()
    }

    /// A training set that keeps what was learned in memory and counts the parts it learned.
    struct Kept<'a> {
        images: crate::learn::InMemory<'a>,
        kept: std::sync::Mutex<std::collections::BTreeMap<String, Array2<f32>>>,
        learned: std::sync::atomic::AtomicUsize,
    }

    impl Training for Kept<'_> {
        type Error = DescriptorError;

        fn n_images(&self) -> usize {
            self.images.n_images()
        }

        fn load(&self, i: usize) -> Result<DynamicImage> {
            self.images.load(i)
        }

        fn learned(
            &self,
            part: Learned,
            identity: Value,
            learn: &mut dyn FnMut() -> Result<Array2<f32>>,
        ) -> Result<Array2<f32>> {
            let key = format!("{}{identity}", part.key());
            if let Some(kept) = self.kept.lock().unwrap().get(&key) {
                return Ok(kept.clone());
            }
            let value = learn()?;
            self.learned
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            self.kept.lock().unwrap().insert(key, value.clone());
            Ok(value)
        }

        fn start(&self, len: usize, label: &str) -> Box<dyn learn::Progress> {
            self.images.start(len, label)
        }

        fn say(&self, _line: &str) {}
    }

    #[test]
    fn fit_is_the_steps_composed() {
        let images: Vec<DynamicImage> = (0..5).map(|s| textured(80, 60, s)).collect();
        let fitted = small().fit(&crate::learn::InMemory::new(&images)).unwrap();
        let by_hand = trained();
        assert_eq!(fitted.fingerprint(), by_hand.fingerprint());
        let probe = textured(80, 60, 9);
        assert_eq!(
            fitted.describe(&probe).unwrap(),
            by_hand.describe(&probe).unwrap()
        );
    }

    #[test]
    fn fit_learns_only_what_its_training_has_not_kept() {
        let images: Vec<DynamicImage> = (0..5).map(|s| textured(80, 60, s)).collect();
        let kept = Kept {
            images: crate::learn::InMemory::new(&images),
            kept: Default::default(),
            learned: Default::default(),
        };
        let first = small().fit(&kept).unwrap();
        assert_eq!(kept.learned.load(std::sync::atomic::Ordering::Relaxed), 2);
        let second = small().fit(&kept).unwrap();
        assert_eq!(kept.learned.load(std::sync::atomic::Ordering::Relaxed), 2);
        assert_eq!(first.fingerprint(), second.fingerprint());
        // Another vocabulary size is another vocabulary, and so another whitening.
        let other = DenseVladParams {
            words: 5,
            ..small().params().clone()
        };
        other.validate().unwrap().fit(&kept).unwrap();
        assert_eq!(kept.learned.load(std::sync::atomic::Ordering::Relaxed), 4);
    }

    #[test]
    fn rootsift_rows_are_unit_l2() {
        let d = small().local_descriptors(&textured(80, 60, 1)).unwrap();
        assert!(d.nrows() > 100);
        for r in d.outer_iter() {
            assert!((r.dot(&r) - 1.0).abs() < 1e-4);
        }
    }

    #[test]
    fn describes_unit_rows_and_flat_images_without_nan() {
        let t = trained();
        assert_eq!(t.dim(), 3);
        let row = t.describe(&textured(80, 60, 2)).unwrap();
        let n: f32 = row.iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-4);
        let flat = DynamicImage::ImageLuma8(GrayImage::from_pixel(50, 40, Luma([90])));
        let row = t.describe(&flat).unwrap();
        assert!(row.iter().all(|v| v.is_finite()));
        let empty = DynamicImage::ImageLuma8(GrayImage::new(0, 0));
        assert!(t.describe(&empty).is_err());
        // The learned state is part of the fingerprint.
        let f = t.fingerprint();
        assert_eq!(f["vocabulary"], json!(t.vocabulary().checksum()));
    }

    #[test]
    fn described_together_equals_one_by_one() {
        let t = trained();
        let images: Vec<DynamicImage> = (10..14).map(|s| textured(80, 60, s)).collect();
        let load = |i: usize| Ok::<_, DescriptorError>(images[i].clone());
        let together = crate::describe_all(&t, images.len(), load, &|| {}).unwrap();
        assert_eq!(t.stage_dim(), Some(t.vocabulary().vlad_dim()));
        for (img, row) in images.iter().zip(together.outer_iter()) {
            let one = t.describe(img).unwrap();
            for (a, b) in one.iter().zip(row.iter()) {
                assert!((a - b).abs() < 1e-5, "{a} {b}");
            }
        }
    }

    #[test]
    fn checks_parameters_and_learned_state() {
        let bad = DenseVladParams {
            sizes: vec![],
            ..DenseVladParams::default()
        };
        assert!(bad.validate().is_err());
        let bad = DenseVladParams {
            step: 0,
            ..DenseVladParams::default()
        };
        assert!(bad.validate().is_err());
        let spec = small();
        let voc = Vocabulary::new(Array2::zeros((5, 128))).unwrap();
        assert!(DenseVlad::new(spec.clone(), voc, None).is_err());
        let voc = Vocabulary::new(Array2::zeros((4, 128))).unwrap();
        assert!(DenseVlad::new(spec, voc, None).is_err());
    }
}
