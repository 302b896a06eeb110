//! CNN techniques through ONNX Runtime: an image is resized, normalised and fed to an ONNX
//! model; a graph output or any intermediate tensor, pooled or flattened and L2-normalised, is
//! its descriptor.
//!
//! Loading the model is the one piece of file IO a technique does: [`OnnxParams::validate`]
//! reads the model file, checks its sha256 (when the parameters pin one), adds the requested intermediate tensor as a graph
//! output (see [`proto`]) and creates the session. Images still come from the caller.
//!
//! The model path in the parameters is resolved as follows: `${VAR}` is replaced by the
//! environment variable `VAR`, and `${VAR:-default}` by `VAR` or, when it is unset or empty,
//! by `default`; a path still relative after that is taken relative to the toolkit's cache
//! ([`runtime::cache_dir`], where `cargo xtask setup` puts models). The manifest entries use
//! `${VPR_OPENNSFW_MODEL:-models/open-nsfw.onnx}`.
//!
//! A model the project cannot pin (one the user exports, e.g. the paper's networks) has no
//! `sha256`: it is loaded unchecked, and the sha256 found ([`OnnxTechnique::model_sha256`])
//! takes the parameter's place in the [fingerprint](Technique::fingerprint), so artifacts of
//! different exports never mix. Callers should say that the model is unpinned
//! ([`OnnxTechnique::is_pinned`]).
//!
//! Two post-processing steps learn state from training images, as DenseVLAD does: `vlad`
//! pooling needs a [`Vocabulary`] of the output's local features (every spatial position's
//! channel vector, L2-normalised, as NetVLAD normalises them), learned by seeded k-means on
//! features of the training images ([`OnnxTechnique::local_features_all`],
//! [`OnnxTechnique::train_vocabulary`]); `pca_whiten` needs a [`PcaWhitening`] of the pooled
//! rows of the training images ([`OnnxTechnique::describe_pooled_all`],
//! [`OnnxTechnique::fit_pca`]); [`LazyOnnx::fit`] runs these steps, each only when the
//! caller's [`Training`] has not kept its result, and returns the fitted technique, whose
//! network is loaded on first use. Their checksums enter the fingerprint. A row is: the output
//! tensor pooled (or VLAD-aggregated: intra-normalised, then L2), L2-normalised when
//! `l2_normalise`, then PCA-whitened and L2-normalised again when `pca_whiten`.
//!
//! Describing is batched: [`OnnxTechnique::describe_batch`] pre-processes a batch in parallel
//! (rayon) and runs it as one tensor; [`OnnxTechnique::describe_all`] also loads the next
//! batch while the current one runs. The [`Technique`] trait's per-image `describe_into` is a
//! batch of one.
//!
//! Techniques that read tensors of the same model with the same input and pre-processing
//! (ResNet stages, one stage pooled two ways) can share one [`network::Network`]:
//! [`share_networks`] gives equal [`OnnxParams::network_key`]s one session returning all their
//! tensors, and [`describe_together`] (or [`crate::describe_all_together`] over any techniques)
//! runs each batch once for all of them, with the rows each would give alone, bit for bit.

pub mod network;
pub mod proto;
pub mod runtime;

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use image::DynamicImage;
use ndarray::{Array2, Array4, ArrayView2, ArrayViewD, ArrayViewMut1, ArrayViewMut2, Axis};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use sha2::{Digest, Sha256};

use self::network::{Network, SharedNetwork};
use crate::kmeans::KMeansOptions;
use crate::learn::{self, Learned, Training, unstack_whitening};
use crate::technique::{MAX_SIDE, MAX_TRAINING_ROWS, Technique};
use crate::vlad::{Assignment, PcaWhitening, Vocabulary};
use crate::{DescriptorError, Result};

/// Bumped whenever the output for the same parameters and model changes.
const VERSION: u32 = 1;

/// The technique kind.
const KIND: &str = "onnx";

/// How many nearest names an unknown tensor name's error lists.
const NEAREST: usize = 5;

/// VLAD words when `vlad_words` is not given.
const DEFAULT_VLAD_WORDS: usize = 64;

/// Local features that train a vocabulary when `vlad_training_features` is not given.
const DEFAULT_VLAD_TRAINING_FEATURES: usize = 100_000;

/// Lloyd iterations of the vocabulary's k-means.
const KMEANS_ITERATIONS: usize = 50;

/// Order of a 4-d image tensor's axes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// Batch, channels, height, width.
    #[default]
    Nchw,
    /// Batch, height, width, channels.
    Nhwc,
}

/// How an image is brought to the network's input size.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ResizePolicy {
    /// Resize to `width`×`height`, ignoring the aspect ratio.
    #[default]
    Stretch,
    /// Resize so that the shorter side is `resize_shorter`, keeping the aspect ratio, then
    /// crop `width`×`height` from the centre.
    ShorterSideCrop,
}

/// Order of the colour channels the network expects.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ColourOrder {
    /// Red, green, blue.
    #[default]
    Rgb,
    /// Blue, green, red (Caffe models).
    Bgr,
}

/// How the output tensor of one image becomes a row.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pooling {
    /// All values in the tensor's own order (channel-major for NCHW).
    #[default]
    Flatten,
    /// Mean over the spatial positions, one value per channel.
    Average,
    /// Maximum over the spatial positions, one value per channel.
    Max,
    /// Generalised mean `(mean(max(x, 1e-6)^p))^(1/p)` over the spatial positions (`gem_p`).
    Gem,
    /// VLAD of the spatial positions' channel vectors (each L2-normalised) against a learned
    /// vocabulary of `vlad_words` words: hard assignment, or NetVLAD's soft assignment with
    /// sharpness `vlad_alpha`; intra-normalised, then L2. `vlad_words × channels` values.
    Vlad,
}

/// How descriptor rows are compared.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Matching {
    /// Cosine similarity.
    #[default]
    Cosine,
    /// Dot product.
    Dot,
}

fn one() -> f32 {
    1.0
}
fn ones() -> [f32; 3] {
    [1.0; 3]
}
fn yes() -> bool {
    true
}
fn eight() -> usize {
    8
}

/// Parameters of an ONNX technique as written in a manifest, not yet checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxParams {
    /// The model file (see the module docs for how it is resolved).
    pub model: String,
    /// The model file's sha256, lower-case hex; checked at load. Absent for a model the
    /// project cannot pin (see the module docs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sha256: Option<String>,
    /// Name of the image input tensor.
    pub input: String,
    /// Axis order of the input tensor.
    #[serde(default)]
    pub layout: Layout,
    /// Network input width.
    pub width: u32,
    /// Network input height.
    pub height: u32,
    /// How images are brought to `width`×`height`.
    #[serde(default)]
    pub resize: ResizePolicy,
    /// Shorter side before the centre crop (only with `shorter-side-crop`); at least
    /// `max(width, height)`.
    #[serde(default)]
    pub resize_shorter: Option<u32>,
    /// Colour order of the input channels.
    #[serde(default)]
    pub colour: ColourOrder,
    /// Factor applied to pixel values in 0..=255 before the mean is subtracted.
    #[serde(default = "one")]
    pub scale: f32,
    /// Subtracted per channel, in the input's channel order (after `colour`).
    #[serde(default)]
    pub mean: [f32; 3],
    /// Divides per channel after the mean, in the input's channel order.
    #[serde(default = "ones")]
    pub std: [f32; 3],
    /// The tensor to describe with: a graph output, or any intermediate tensor by name.
    pub output: String,
    /// Axis order of a 4-d output tensor (for pooling).
    #[serde(default)]
    pub output_layout: Layout,
    /// How one image's output becomes a row.
    #[serde(default)]
    pub pooling: Pooling,
    /// The GeM exponent (only with `gem`; default 3).
    #[serde(default)]
    pub gem_p: Option<f32>,
    /// VLAD words (only with `vlad` pooling; default 64).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vlad_words: Option<usize>,
    /// Soft-assignment sharpness α of `vlad` pooling (weights `softmax(−α‖x − c‖²)`); absent
    /// means hard assignment.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vlad_alpha: Option<f32>,
    /// At most this many local features, taken evenly over the training images, train the
    /// vocabulary (only with `vlad`; default 100 000).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vlad_training_features: Option<usize>,
    /// Seed of the vocabulary's k-means++ (only with `vlad`; default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vlad_seed: Option<u64>,
    /// Whether rows are scaled to unit length.
    #[serde(default = "yes")]
    pub l2_normalise: bool,
    /// PCA-whitens the rows to this many dimensions (at most the training images less one),
    /// learned on training images, then L2-normalises them; absent means no whitening.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pca_whiten: Option<usize>,
    /// How rows are compared.
    #[serde(default)]
    pub matching: Matching,
    /// Images per inference run.
    #[serde(default = "eight")]
    pub batch_size: usize,
    /// ONNX Runtime's intra-op threads (0 = its default, one per core).
    #[serde(default)]
    pub intra_threads: usize,
    /// Whether ONNX Runtime's intra-op threads spin waiting for work between runs (its default,
    /// `true`); off, they yield the cores to the pre-processing of the next batch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intra_spinning: Option<bool>,
}

/// A loaded, checked ONNX technique: a tensor of a [`Network`] (its own, or one it shares with
/// the other techniques of that network) and how it becomes a row.
pub struct OnnxTechnique {
    params: OnnxParams,
    network: Arc<Network>,
    /// Where its tensor is among the network's outputs.
    output_idx: usize,
    /// One image's output shape.
    sample_shape: Vec<usize>,
    /// Values per row after pooling, before any whitening.
    pooled_dim: usize,
    /// The `vlad` pooling's words, once learned.
    vocabulary: Option<Vocabulary>,
    /// The whitening, once learned.
    pca: Option<Arc<PcaWhitening>>,
}

impl std::fmt::Debug for OnnxTechnique {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxTechnique")
            .field("params", &self.params)
            .field("path", &self.network.path())
            .field("sample_shape", &self.sample_shape)
            .field("pooled_dim", &self.pooled_dim)
            .finish_non_exhaustive()
    }
}

fn param(param: &str, reason: impl Into<String>) -> DescriptorError {
    DescriptorError::Param {
        technique: KIND,
        param: param.into(),
        reason: reason.into(),
    }
}

/// Resolves a model path as the module docs describe.
pub fn resolve_model_path(spec: &str) -> Result<PathBuf> {
    let mut out = String::new();
    let mut rest = spec;
    while let Some(start) = rest.find("${") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        let end = after
            .find('}')
            .ok_or_else(|| param("model", format!("`{spec}`: unclosed `${{`")))?;
        let inner = &after[..end];
        let (var, default) = match inner.split_once(":-") {
            Some((v, d)) => (v, Some(d)),
            None => (inner, None),
        };
        match (std::env::var(var).ok().filter(|v| !v.is_empty()), default) {
            (Some(v), _) => out.push_str(&v),
            (None, Some(d)) => out.push_str(d),
            (None, None) => {
                return Err(param(
                    "model",
                    format!(
                        "`{spec}`: environment variable {var} is not set (run `cargo xtask setup` \
                         and source env.sh from the cache, or set it)"
                    ),
                ));
            }
        }
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    let path = PathBuf::from(out);
    if path.is_relative() {
        let cache = runtime::cache_dir().ok_or_else(|| {
            param(
                "model",
                format!("`{spec}` is relative but there is no cache folder (set VPR_CACHE)"),
            )
        })?;
        return Ok(cache.join(path));
    }
    Ok(path)
}

impl OnnxParams {
    /// Checks the parameters, loads and checks the model and creates its session.
    pub fn validate(self) -> Result<OnnxTechnique> {
        self.check()?;
        let path = resolve_model_path(&self.model)?;
        OnnxTechnique::load(self, path)
    }

    /// What determines the descriptors, known before the model is loaded: the parameters
    /// (the model identified by its checksum, not by where it lies) and the code version. An
    /// unpinned entry (no `sha256`) is identified by `found_sha256`, the sha256 its model file
    /// was found to have. Batch size and threading only change rounding in the last bits, so
    /// they stay out.
    pub fn fingerprint(&self, found_sha256: Option<&str>) -> Value {
        let mut params = serde_json::to_value(self).unwrap_or(Value::Null);
        if let Some(map) = params.as_object_mut() {
            if let (None, Some(found)) = (&self.sha256, found_sha256) {
                map.insert("sha256".into(), Value::String(found.to_owned()));
            }
            map.remove("model");
            map.remove("batch_size");
            map.remove("intra_threads");
            map.remove("intra_spinning");
        }
        json!({ "kind": KIND, "version": VERSION, "params": params })
    }

    /// Checks the parameters alone, without touching the model file.
    pub fn check(&self) -> Result<()> {
        if let Some(sha) = &self.sha256
            && (sha.len() != 64 || !sha.bytes().all(|b| b.is_ascii_hexdigit()))
        {
            return Err(param("sha256", "must be 64 hex digits"));
        }
        for (name, side) in [("width", self.width), ("height", self.height)] {
            if !(1..=MAX_SIDE).contains(&side) {
                return Err(param(name, format!("{side} is outside 1..={MAX_SIDE}")));
            }
        }
        if let Some(s) = self.resize_shorter
            && s > MAX_SIDE
        {
            return Err(param("resize_shorter", format!("{s} is above {MAX_SIDE}")));
        }
        match (self.resize, self.resize_shorter) {
            (ResizePolicy::Stretch, Some(_)) => {
                return Err(param(
                    "resize_shorter",
                    "only used with `shorter-side-crop`",
                ));
            }
            (ResizePolicy::ShorterSideCrop, None) => {
                return Err(param("resize_shorter", "required with `shorter-side-crop`"));
            }
            (ResizePolicy::ShorterSideCrop, Some(s)) if s < self.width.max(self.height) => {
                return Err(param(
                    "resize_shorter",
                    format!(
                        "{s} is smaller than the {}x{} crop",
                        self.width, self.height
                    ),
                ));
            }
            _ => {}
        }
        if !self.scale.is_finite() || self.scale == 0.0 {
            return Err(param("scale", "must be finite and non-zero"));
        }
        if self.mean.iter().any(|m| !m.is_finite()) {
            return Err(param("mean", "must be finite"));
        }
        if self.std.iter().any(|s| !s.is_finite() || *s == 0.0) {
            return Err(param("std", "must be finite and non-zero"));
        }
        match (self.pooling, self.gem_p) {
            (Pooling::Gem, Some(p)) if !(p.is_finite() && p > 0.0) => {
                return Err(param("gem_p", format!("{p} is not a positive number")));
            }
            (Pooling::Gem, _) | (_, None) => {}
            (_, Some(_)) => return Err(param("gem_p", "only used with `gem` pooling")),
        }
        let vlad = self.pooling == Pooling::Vlad;
        let vlad_only = [
            ("vlad_words", self.vlad_words.is_some()),
            ("vlad_alpha", self.vlad_alpha.is_some()),
            (
                "vlad_training_features",
                self.vlad_training_features.is_some(),
            ),
            ("vlad_seed", self.vlad_seed.is_some()),
        ];
        if let Some((name, _)) = vlad_only.iter().find(|(_, set)| *set && !vlad) {
            return Err(param(name, "only used with `vlad` pooling"));
        }
        if let Some(k) = self.vlad_words
            && !(1..=4096).contains(&k)
        {
            return Err(param("vlad_words", format!("{k} is outside 1..=4096")));
        }
        if let Some(a) = self.vlad_alpha
            && !(a.is_finite() && a > 0.0)
        {
            return Err(param("vlad_alpha", format!("{a} is not a positive number")));
        }
        if let Some(n) = self.vlad_training_features
            && n < self.words()
        {
            return Err(param(
                "vlad_training_features",
                format!("{n} features cannot train {} words", self.words()),
            ));
        }
        if let Some(n) = self.vlad_training_features
            && n > MAX_TRAINING_ROWS
        {
            return Err(param(
                "vlad_training_features",
                format!("{n} is above {MAX_TRAINING_ROWS}"),
            ));
        }
        if let Some(d) = self.pca_whiten
            && !(1..=4096).contains(&d)
        {
            return Err(param(
                "pca_whiten",
                format!("{d} is outside 1..=4096 (leave it out for no whitening)"),
            ));
        }
        // One batch's input tensor is batch × 3 × width × height f32 values; keep it within
        // 1 GiB so that a batch size cannot ask for more memory than the images need.
        let batch_values =
            self.batch_size as u64 * 3 * u64::from(self.width) * u64::from(self.height);
        if self.batch_size == 0 || batch_values > 1 << 28 {
            return Err(param(
                "batch_size",
                format!(
                    "{} is outside 1..={} for {}x{} inputs (a batch's input tensor stays within 1 GiB)",
                    self.batch_size,
                    (1u64 << 28) / (3 * u64::from(self.width) * u64::from(self.height)).max(1),
                    self.width,
                    self.height
                ),
            ));
        }
        if self.input.is_empty() || self.output.is_empty() {
            return Err(param("output", "tensor names must not be empty"));
        }
        Ok(())
    }

    /// What the technique learns from training images: a vocabulary for `vlad` pooling, a
    /// whitening for `pca_whiten`.
    pub fn learns(&self) -> crate::spec::Learns {
        crate::spec::Learns {
            vocabulary: self.pooling == Pooling::Vlad,
            whitening: self.pca_whiten.is_some(),
        }
    }

    /// The `vlad` pooling's word count.
    fn words(&self) -> usize {
        self.vlad_words.unwrap_or(DEFAULT_VLAD_WORDS)
    }

    /// The input tensor's shape for `n` images (-1 for `n = None`).
    fn input_shape(&self, n: Option<usize>) -> Vec<i64> {
        let n = n.map_or(-1, |n| n as i64);
        let (h, w) = (i64::from(self.height), i64::from(self.width));
        match self.layout {
            Layout::Nchw => vec![n, 3, h, w],
            Layout::Nhwc => vec![n, h, w, 3],
        }
    }
}

/// The sha256 of `bytes` as lower-case hex, as `sha256` parameters are written.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

impl OnnxTechnique {
    fn load(params: OnnxParams, path: PathBuf) -> Result<Self> {
        let network = Network::load(&params, path, &[params.output.as_str()])?;
        Self::on(Arc::new(network), params)
    }

    /// The technique of `params` reading its tensor from `network`, which must return it.
    pub(crate) fn on(network: Arc<Network>, params: OnnxParams) -> Result<Self> {
        let (output_idx, shape) = network.output(&params.output).ok_or_else(|| {
            param(
                "output",
                format!(
                    "`{}` is not among the shared network's outputs",
                    params.output
                ),
            )
        })?;
        let sample_shape = shape.to_vec();
        let mut technique = OnnxTechnique {
            params,
            network,
            output_idx,
            sample_shape: Vec::new(),
            pooled_dim: 0,
            vocabulary: None,
            pca: None,
        };
        let channels = |shape: &[usize]| match technique.params.output_layout {
            Layout::Nchw => shape[0],
            Layout::Nhwc => shape[2],
        };
        let dim = match (technique.params.pooling, sample_shape.len()) {
            (Pooling::Flatten, _) => sample_shape.iter().product(),
            (Pooling::Vlad, 3) => technique.params.words() * channels(&sample_shape),
            (Pooling::Vlad, _) => {
                return Err(param(
                    "pooling",
                    format!(
                        "vlad pooling needs a 4-d output of local features, `{}` has shape {:?} per image",
                        technique.params.output, sample_shape
                    ),
                ));
            }
            (_, 1) => sample_shape[0],
            (_, 3) => channels(&sample_shape),
            (p, _) => {
                return Err(param(
                    "pooling",
                    format!(
                        "{p:?} pooling needs a 4-d (or 2-d) output, `{}` has shape {:?} per image",
                        technique.params.output, sample_shape
                    )
                    .to_lowercase(),
                ));
            }
        };
        if dim == 0 {
            return Err(param(
                "output",
                format!("`{}` is empty", technique.params.output),
            ));
        }
        technique.sample_shape = sample_shape;
        technique.pooled_dim = dim;
        Ok(technique)
    }

    /// The validated parameters.
    pub fn params(&self) -> &OnnxParams {
        &self.params
    }

    /// The resolved model file.
    pub fn model_path(&self) -> &Path {
        self.network.path()
    }

    /// The sha256 of the model file as loaded (lower-case hex).
    pub fn model_sha256(&self) -> &str {
        self.network.model_sha256()
    }

    /// Whether the parameters pin the model's sha256 (else it was loaded unchecked).
    pub fn is_pinned(&self) -> bool {
        self.params.sha256.is_some()
    }

    /// One image's output tensor shape, before pooling.
    pub fn output_shape(&self) -> &[usize] {
        &self.sample_shape
    }

    /// Pre-processes one image into `out` (one sample of the input tensor, in its layout).
    pub fn preprocess_into(&self, image: &DynamicImage, out: &mut [f32]) -> Result<()> {
        self.network.preprocess_into(image, out)
    }

    /// Whether `other` reads its tensor from the same loaded network, so that one pass
    /// describes both ([`describe_together`]).
    pub fn shares_network_with(&self, other: &OnnxTechnique) -> bool {
        Arc::ptr_eq(&self.network, &other.network)
    }

    /// One image's output as local features: a row per spatial position, its channel vector
    /// L2-normalised.
    fn local_features(&self, sample: ArrayViewD<'_, f32>) -> Array2<f32> {
        let s = sample.shape();
        let (c_axis, channels) = match self.params.output_layout {
            Layout::Nchw => (0, s[0]),
            Layout::Nhwc => (2, s[2]),
        };
        let positions = sample.len() / channels.max(1);
        let mut out = Array2::<f32>::zeros((positions, channels));
        for (c, lane) in sample.axis_iter(Axis(c_axis)).enumerate() {
            for (o, &v) in out.column_mut(c).iter_mut().zip(lane.iter()) {
                *o = v;
            }
        }
        for row in out.outer_iter_mut() {
            crate::vlad::l2_normalise(row);
        }
        out
    }

    /// Turns one image's output into its pooled row (before any whitening).
    fn postprocess(
        &self,
        sample: ArrayViewD<'_, f32>,
        mut row: ArrayViewMut1<'_, f32>,
    ) -> Result<()> {
        let p = &self.params;
        let spatial = |c_axis: usize| {
            // (channels, positions) view of a 3-d sample.
            let s = sample.shape();
            let (c, hw) = (s[c_axis], s.iter().product::<usize>() / s[c_axis].max(1));
            (c, hw)
        };
        match (p.pooling, sample.ndim()) {
            (Pooling::Vlad, _) => {
                let vocabulary = self
                    .vocabulary
                    .as_ref()
                    .ok_or_else(|| self.untrained("vocabulary"))?;
                let assignment = match p.vlad_alpha {
                    Some(alpha) => Assignment::Soft { alpha },
                    None => Assignment::Hard,
                };
                let features = self.local_features(sample);
                crate::vlad::vlad(
                    features.view(),
                    vocabulary,
                    assignment,
                    false,
                    row.view_mut(),
                )?;
            }
            (Pooling::Flatten, _) | (_, 1) => {
                for (o, v) in row.iter_mut().zip(sample.iter()) {
                    *o = *v;
                }
            }
            (pool, _) => {
                let c_axis = match p.output_layout {
                    Layout::Nchw => 0,
                    Layout::Nhwc => 2,
                };
                let (_, hw) = spatial(c_axis);
                let gem_p = p.gem_p.unwrap_or(3.0);
                for (c, o) in row.iter_mut().enumerate() {
                    let lane = sample.index_axis(Axis(c_axis), c);
                    *o = match pool {
                        Pooling::Average => lane.sum() / hw as f32,
                        Pooling::Max => lane.fold(f32::NEG_INFINITY, |m, &v| m.max(v)),
                        _ => {
                            let s: f32 = lane.iter().map(|&v| v.max(1e-6).powf(gem_p)).sum();
                            (s / hw as f32).powf(1.0 / gem_p)
                        }
                    };
                }
            }
        }
        if p.l2_normalise {
            crate::vlad::l2_normalise(row);
        }
        Ok(())
    }

    /// The error for describing before the learned state `what` is set.
    fn untrained(&self, what: &str) -> DescriptorError {
        DescriptorError::Training {
            what: "onnx",
            reason: format!(
                "model {}: its {what} is not learned yet (learn it on training images first)",
                self.network.path().display()
            ),
        }
    }

    /// Whitens pooled rows when the parameters ask for it (then L2-normalises them).
    fn finish(&self, pooled: Array2<f32>) -> Result<Array2<f32>> {
        if self.params.pca_whiten.is_none() {
            return Ok(pooled);
        }
        let pca = self
            .pca
            .as_ref()
            .ok_or_else(|| self.untrained("pca-whitening"))?;
        let mut out = pca.apply_rows(pooled.view());
        for row in out.outer_iter_mut() {
            crate::vlad::l2_normalise(row);
        }
        Ok(out)
    }

    /// Runs a prepared tensor and hands its checked output (one sample per image) to `f`.
    fn infer_with<T>(
        &self,
        batch: Array4<f32>,
        f: impl FnOnce(ArrayViewD<'_, f32>) -> Result<T>,
    ) -> Result<T> {
        self.network
            .infer_with(batch, |views| f(views[self.output_idx].view()))
    }

    /// Post-processes this technique's output of a batch into pooled rows.
    fn pool(&self, out: ArrayViewD<'_, f32>) -> Result<Array2<f32>> {
        let mut rows = Array2::<f32>::zeros((out.shape()[0], self.pooled_dim));
        for (sample, row) in out.outer_iter().zip(rows.outer_iter_mut()) {
            self.postprocess(sample, row)?;
        }
        Ok(rows)
    }

    /// Runs a prepared tensor and post-processes it into pooled rows.
    fn infer(&self, batch: Array4<f32>) -> Result<Array2<f32>> {
        self.infer_with(batch, |out| self.pool(out))
    }

    fn describe_refs(&self, images: &[&DynamicImage]) -> Result<Array2<f32>> {
        let mut out = Array2::<f32>::zeros((images.len(), self.pooled_dim));
        for (chunk, mut rows) in images
            .chunks(self.params.batch_size)
            .zip(out.axis_chunks_iter_mut(Axis(0), self.params.batch_size))
        {
            rows.assign(&self.infer(self.network.prepare(chunk)?)?);
        }
        self.finish(out)
    }

    /// Describes images in batches of `batch_size` (pre-processing in parallel) into an
    /// `images.len() × dim` matrix.
    pub fn describe_batch(&self, images: &[DynamicImage]) -> Result<Array2<f32>> {
        let refs: Vec<&DynamicImage> = images.iter().collect();
        self.describe_refs(&refs)
    }

    /// Describes `n` images into an `n × dim` matrix: `load(i)` decodes image `i` (the
    /// caller's IO). Each batch is loaded and pre-processed in parallel while the previous one
    /// runs; `tick` is called once per image, for progress.
    pub fn describe_all<E>(
        &self,
        n: usize,
        load: impl Fn(usize) -> std::result::Result<DynamicImage, E> + Sync,
        tick: &(dyn Fn() + Sync),
    ) -> std::result::Result<Array2<f32>, E>
    where
        E: From<DescriptorError> + Send,
    {
        let pooled = self.describe_pooled_all(n, load, tick)?;
        Ok(self.finish(pooled)?)
    }

    /// As [`describe_all`](Self::describe_all), but the rows before any whitening (of
    /// [`pooled_dim`](Self::pooled_dim) values): what the whitening is learned from.
    pub fn describe_pooled_all<E>(
        &self,
        n: usize,
        load: impl Fn(usize) -> std::result::Result<DynamicImage, E> + Sync,
        tick: &(dyn Fn() + Sync),
    ) -> std::result::Result<Array2<f32>, E>
    where
        E: From<DescriptorError> + Send,
    {
        let mut out = Array2::<f32>::zeros((n, self.pooled_dim));
        self.network.run_all(n, load, |start, batch| {
            let rows = self.infer(batch)?;
            out.slice_mut(ndarray::s![start..start + rows.nrows(), ..])
                .assign(&rows);
            for _ in 0..rows.nrows() {
                tick();
            }
            Ok(())
        })?;
        Ok(out)
    }

    /// The local features of `n` images (see [`Pooling::Vlad`]), at most `quota` of each,
    /// evenly spaced over its positions: what the vocabulary is learned from.
    pub fn local_features_all<E>(
        &self,
        n: usize,
        quota: usize,
        load: impl Fn(usize) -> std::result::Result<DynamicImage, E> + Sync,
        tick: &(dyn Fn() + Sync),
    ) -> std::result::Result<Array2<f32>, E>
    where
        E: From<DescriptorError> + Send,
    {
        if self.sample_shape.len() != 3 {
            return Err(param(
                "output",
                format!(
                    "`{}` has shape {:?} per image, not a map of local features",
                    self.params.output, self.sample_shape
                ),
            )
            .into());
        }
        let mut parts: Vec<Array2<f32>> = Vec::with_capacity(n);
        self.network.run_all(n, load, |_, batch| {
            self.infer_with(batch, |out| {
                for sample in out.outer_iter() {
                    let all = self.local_features(sample);
                    let m = all.nrows();
                    parts.push(if m <= quota {
                        all
                    } else {
                        let picks: Vec<usize> = (0..quota).map(|i| i * m / quota).collect();
                        all.select(Axis(0), &picks)
                    });
                    tick();
                }
                Ok(())
            })
        })?;
        let views: Vec<_> = parts.iter().map(|p| p.view()).collect();
        let channels = self.vlad_channels();
        if views.is_empty() {
            return Ok(Array2::zeros((0, channels)));
        }
        Ok(ndarray::concatenate(Axis(0), &views).map_err(|e| param("output", e.to_string()))?)
    }

    /// Channels of the output's local features.
    fn vlad_channels(&self) -> usize {
        match (self.sample_shape.len(), self.params.output_layout) {
            (3, Layout::Nchw) => self.sample_shape[0],
            (3, Layout::Nhwc) => self.sample_shape[2],
            _ => 0,
        }
    }

    /// Values per row before any whitening.
    pub fn pooled_dim(&self) -> usize {
        self.pooled_dim
    }

    /// Local features per image that train the vocabulary when `n` training images share the
    /// `vlad_training_features` budget.
    pub fn vlad_quota(&self, n: usize) -> usize {
        self.params
            .vlad_training_features
            .unwrap_or(DEFAULT_VLAD_TRAINING_FEATURES)
            .div_ceil(n.max(1))
    }

    /// Learns the `vlad` pooling's vocabulary from local features (rows), by k-means++ seeded
    /// by `vlad_seed`; the parameters' budget of features is kept (the first ones).
    pub fn train_vocabulary(&self, features: ArrayView2<'_, f32>) -> Result<Vocabulary> {
        let cap = self
            .params
            .vlad_training_features
            .unwrap_or(DEFAULT_VLAD_TRAINING_FEATURES);
        let features = features.slice(ndarray::s![..features.nrows().min(cap), ..]);
        Vocabulary::train(
            features,
            &KMeansOptions {
                k: self.params.words(),
                max_iterations: KMEANS_ITERATIONS,
                seed: self.params.vlad_seed.unwrap_or(0),
            },
        )
    }

    /// Sets the `vlad` pooling's vocabulary (learned by [`train_vocabulary`](Self::train_vocabulary)
    /// or loaded); it must have `vlad_words` words of the output's channel count.
    pub fn set_vocabulary(&mut self, vocabulary: Vocabulary) -> Result<()> {
        if self.params.pooling != Pooling::Vlad {
            return Err(param("pooling", "only `vlad` pooling has a vocabulary"));
        }
        let want = (self.params.words(), self.vlad_channels());
        let got = (vocabulary.words(), vocabulary.descriptor_dim());
        if got != want {
            return Err(DescriptorError::Training {
                what: "vocabulary",
                reason: format!(
                    "{}x{} centres for {} words of {} channels",
                    got.0, got.1, want.0, want.1
                ),
            });
        }
        self.vocabulary = Some(vocabulary);
        Ok(())
    }

    /// Learns the whitening from pooled rows of training images (rows of
    /// [`describe_pooled_all`](Self::describe_pooled_all)); `None` without `pca_whiten`.
    pub fn fit_pca(&self, pooled: ArrayView2<'_, f32>) -> Result<Option<PcaWhitening>> {
        match self.params.pca_whiten {
            None => Ok(None),
            Some(dims) => PcaWhitening::fit(pooled, dims).map(Some),
        }
    }

    /// Sets the whitening (fitted by [`fit_pca`](Self::fit_pca) or loaded): its input must be
    /// the pooled rows.
    pub fn set_pca(&mut self, pca: Arc<PcaWhitening>) -> Result<()> {
        if self.params.pca_whiten.is_none() {
            return Err(param(
                "pca_whiten",
                "is not set: there is no whitening to set",
            ));
        }
        if pca.input_dim() != self.pooled_dim {
            return Err(DescriptorError::Training {
                what: "pca-whitening",
                reason: format!(
                    "it takes {} values, the pooled rows have {}",
                    pca.input_dim(),
                    self.pooled_dim
                ),
            });
        }
        self.pca = Some(pca);
        Ok(())
    }
}

/// An ONNX technique whose network is loaded (read, checked, given a session) only when it first
/// has images to describe, so that a run that finds everything it needs kept never pays for it;
/// what it learned ([`LazyOnnx::fit`]) is fixed from then on.
pub struct LazyOnnx {
    /// Its checked parameters.
    params: OnnxParams,
    /// What determines its descriptors, without the learned state.
    base_fingerprint: Value,
    /// The `vlad` pooling's vocabulary, once learned.
    vocabulary: Option<Vocabulary>,
    /// The whitening, once learned.
    pca: Option<Arc<PcaWhitening>>,
    /// The sha256 its unpinned model was found to have.
    found_sha256: Option<String>,
    /// The network it shares with other techniques ([`share_networks`]), if any.
    shared: Option<Arc<SharedNetwork>>,
    /// The loaded technique.
    loaded: OnceLock<OnnxTechnique>,
}

impl std::fmt::Debug for LazyOnnx {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LazyOnnx")
            .field("model", &self.params.model)
            .field("output", &self.params.output)
            .field("loaded", &self.loaded.get().is_some())
            .finish_non_exhaustive()
    }
}

impl LazyOnnx {
    /// The technique of `params`, checked without touching the model; `found_sha256` is the
    /// sha256 the model file was found to have when the parameters pin none (it keys the
    /// descriptors in the parameter's place).
    pub fn new(params: OnnxParams, found_sha256: Option<&str>) -> Result<Self> {
        params.check()?;
        Ok(LazyOnnx {
            base_fingerprint: params.fingerprint(found_sha256),
            params,
            vocabulary: None,
            pca: None,
            found_sha256: found_sha256.map(str::to_owned),
            shared: None,
            loaded: OnceLock::new(),
        })
    }

    /// What determines its descriptors (no model loading needed).
    pub fn fingerprint(&self) -> Value {
        learned_fingerprint(
            self.base_fingerprint.clone(),
            self.vocabulary.as_ref(),
            self.pca.as_deref(),
        )
    }

    /// Its checked parameters.
    pub fn params(&self) -> &OnnxParams {
        &self.params
    }

    /// What decides its network pass ([`OnnxParams::network_key`]).
    pub fn network_key(&self) -> Value {
        self.params.network_key(self.found_sha256.as_deref())
    }

    /// The network it shares with other techniques, once [`share_networks`] found some.
    pub fn shared_network(&self) -> Option<&Arc<SharedNetwork>> {
        self.shared.as_ref()
    }

    /// The loaded technique, loading it on the first call.
    pub fn get(&self) -> Result<&OnnxTechnique> {
        if let Some(t) = self.loaded.get() {
            return Ok(t);
        }
        let mut t = match &self.shared {
            Some(shared) => OnnxTechnique::on(shared.get()?, self.params.clone())?,
            None => self.params.clone().validate()?,
        };
        if let Some(v) = &self.vocabulary {
            t.set_vocabulary(v.clone())?;
        }
        if let Some(p) = &self.pca {
            t.set_pca(Arc::clone(p))?;
        }
        Ok(self.loaded.get_or_init(|| t))
    }

    /// Fits what the technique learns on `training`: the `vlad` vocabulary (k-means on an even
    /// share of the training images' local features), then the whitening of their pooled rows.
    /// Each part is learned only when `training` has not kept it, and the network is loaded
    /// only to learn one.
    pub fn fit<T: Training>(mut self, training: &T) -> std::result::Result<Self, T::Error> {
        let n = training.n_images();
        let learns = self.params.learns();
        if learns.vocabulary {
            let identity = json!({ "technique": self.fingerprint(), "version": learn::VERSION });
            let centres = training.learned(Learned::Vocabulary, identity, &mut || {
                let t = self.get()?;
                let bar = training.start(n, "vocabulary samples");
                let load = |i: usize| training.load(i);
                let features = t.local_features_all(n, t.vlad_quota(n), load, &|| bar.inc())?;
                bar.finish();
                training.say(&format!(
                    "learning the vlad vocabulary from {} local features of {n} training images",
                    features.nrows()
                ));
                Ok(t.train_vocabulary(features.view())?.centres().to_owned())
            })?;
            let vocabulary = Vocabulary::new(centres)?;
            if let Some(t) = self.loaded.get_mut() {
                t.set_vocabulary(vocabulary.clone())?;
            }
            self.vocabulary = Some(vocabulary);
        }
        if learns.whitening {
            let identity = json!({ "technique": self.fingerprint(), "version": learn::VERSION });
            let stacked = training.learned(Learned::Whitening, identity, &mut || {
                let t = self.get()?;
                let bar = training.start(n, "pca rows");
                let rows = t.describe_pooled_all(n, |i| training.load(i), &|| bar.inc())?;
                bar.finish();
                training.say(&format!("learning the pca-whitening of {n} training rows"));
                Ok(learn::fitted_whitening(t.fit_pca(rows.view())?)?)
            })?;
            let pca = Arc::new(unstack_whitening(&stacked)?);
            if let Some(t) = self.loaded.get_mut() {
                t.set_pca(Arc::clone(&pca))?;
            }
            self.pca = Some(pca);
        }
        Ok(self)
    }
}

/// Lets techniques of one network share it: those with equal
/// [`network_key`](LazyOnnx::network_key)s get one [`SharedNetwork`] returning every tensor they
/// read, so that [`describe_together`] describes them in one pass. A technique already loaded
/// on its own drops that network and loads the shared one on next use; its learned state is
/// kept. Call it once every technique is fitted (fitting loads a network only to learn).
pub fn share_networks(techniques: &mut [&mut LazyOnnx]) {
    let mut groups: Vec<(Value, Vec<usize>)> = Vec::new();
    for (i, t) in techniques.iter().enumerate() {
        let key = t.network_key();
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, members)) => members.push(i),
            None => groups.push((key, vec![i])),
        }
    }
    for (_, members) in groups.into_iter().filter(|(_, m)| m.len() > 1) {
        let mut outputs: Vec<String> = Vec::new();
        for &i in &members {
            let output = &techniques[i].params.output;
            if !outputs.contains(output) {
                outputs.push(output.clone());
            }
        }
        let params = techniques[members[0]].params.clone();
        let shared = Arc::new(SharedNetwork::new(params, outputs));
        for &i in &members {
            let t = &mut *techniques[i];
            t.shared = Some(Arc::clone(&shared));
            t.loaded = OnceLock::new();
        }
    }
}

/// Describes `n` images with techniques that read one network
/// ([`OnnxTechnique::shares_network_with`]) in one pass: each batch runs once and every
/// technique pools its own tensor of it. The rows equal each technique's own
/// [`describe_all`](OnnxTechnique::describe_all) bit for bit. `tick` is called once per image.
pub fn describe_together<E>(
    techniques: &[&OnnxTechnique],
    n: usize,
    load: impl Fn(usize) -> std::result::Result<DynamicImage, E> + Sync,
    tick: &(dyn Fn() + Sync),
) -> std::result::Result<Vec<Array2<f32>>, E>
where
    E: From<DescriptorError> + Send,
{
    let Some(first) = techniques.first() else {
        return Ok(Vec::new());
    };
    check_shared(first, techniques)?;
    let mut pooled: Vec<Array2<f32>> = techniques
        .iter()
        .map(|t| Array2::zeros((n, t.pooled_dim)))
        .collect();
    first.network.run_all(n, load, |start, batch| {
        let rows = pool_together(techniques, batch)?;
        for (out, rows) in pooled.iter_mut().zip(&rows) {
            out.slice_mut(ndarray::s![start..start + rows.nrows(), ..])
                .assign(rows);
        }
        for _ in 0..rows.first().map_or(0, Array2::nrows) {
            tick();
        }
        Ok(())
    })?;
    let finished = techniques
        .iter()
        .zip(pooled)
        .map(|(t, p)| t.finish(p))
        .collect::<Result<Vec<_>>>()?;
    Ok(finished)
}

/// One image described by techniques that read one network, in one run: a row per technique
/// (as each one's [`Technique::describe`]).
pub fn describe_image_together(
    techniques: &[&OnnxTechnique],
    image: &DynamicImage,
) -> Result<Vec<Vec<f32>>> {
    let Some(first) = techniques.first() else {
        return Ok(Vec::new());
    };
    check_shared(first, techniques)?;
    let rows = pool_together(techniques, first.network.prepare(&[image])?)?;
    techniques
        .iter()
        .zip(rows)
        .map(|(t, r)| Ok(t.finish(r)?.row(0).to_vec()))
        .collect()
}

/// An error unless every technique reads `first`'s network.
fn check_shared(first: &OnnxTechnique, techniques: &[&OnnxTechnique]) -> Result<()> {
    match techniques.iter().find(|t| !t.shares_network_with(first)) {
        None => Ok(()),
        Some(other) => Err(param(
            "model",
            format!(
                "`{}` of {} and `{}` of {} are not read from one network",
                first.params.output,
                first.network.path().display(),
                other.params.output,
                other.network.path().display()
            ),
        )),
    }
}

/// Runs a prepared batch once and pools every technique's tensor of it.
fn pool_together(techniques: &[&OnnxTechnique], batch: Array4<f32>) -> Result<Vec<Array2<f32>>> {
    let network = &techniques[0].network;
    network.infer_with(batch, |views| {
        techniques
            .iter()
            .map(|t| t.pool(views[t.output_idx].view()))
            .collect()
    })
}

/// A fingerprint of [`OnnxParams::fingerprint`] with the checksums of the learned state added
/// (what [`OnnxTechnique`]'s fingerprint is once the state is set).
pub fn learned_fingerprint(
    mut params: Value,
    vocabulary: Option<&Vocabulary>,
    pca: Option<&PcaWhitening>,
) -> Value {
    if let Some(map) = params.as_object_mut() {
        if let Some(v) = vocabulary {
            map.insert("vocabulary".into(), Value::String(v.checksum()));
            // Hard assignment became exact (`nearest`): words of near ties may differ from
            // descriptors made before.
            map.insert("vlad_assignment".into(), Value::from(2));
        }
        if let Some(p) = pca {
            map.insert("pca".into(), Value::String(p.checksum()));
        }
    }
    params
}

impl Technique for OnnxTechnique {
    fn kind(&self) -> &'static str {
        KIND
    }

    fn as_onnx(&self) -> Option<&OnnxTechnique> {
        Some(self)
    }

    /// The row length: the whitening's output once it is set, else the pooled length.
    fn dim(&self) -> usize {
        self.pca
            .as_ref()
            .map_or(self.pooled_dim, |p| p.output_dim())
    }

    fn fingerprint(&self) -> Value {
        learned_fingerprint(
            self.params.fingerprint(Some(self.network.model_sha256())),
            self.vocabulary.as_ref(),
            self.pca.as_deref(),
        )
    }

    fn describe_into(&self, image: &DynamicImage, mut out: ArrayViewMut1<'_, f32>) -> Result<()> {
        if out.len() != self.dim() {
            return Err(DescriptorError::Dim {
                technique: KIND,
                found: out.len(),
                expected: self.dim(),
            });
        }
        let rows = self.describe_refs(&[image])?;
        out.assign(&rows.row(0));
        Ok(())
    }

    /// In batches of `batch_size`, each loaded and pre-processed while the previous one runs
    /// (as [`OnnxTechnique::describe_all`]).
    fn describe_rows(
        &self,
        start: usize,
        mut out: ArrayViewMut2<'_, f32>,
        load: &crate::LoadImage<'_>,
        tick: &(dyn Fn() + Sync),
    ) -> Result<()> {
        let pooled = self.describe_pooled_all(out.nrows(), |i| load(start + i), tick)?;
        out.assign(&self.finish(pooled)?);
        Ok(())
    }

    fn score_rows(
        &self,
        queries: ArrayView2<'_, f32>,
        refs: ArrayView2<'_, f32>,
    ) -> Result<Array2<f32>> {
        match self.params.matching {
            Matching::Cosine => crate::matching::cosine_similarity(self.kind(), queries, refs),
            Matching::Dot => crate::matching::similarity_dot(self.kind(), queries, refs),
        }
    }
}
