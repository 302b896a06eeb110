//! One ONNX model with its session and pre-processing: what several techniques share when they
//! read different tensors of the same network (ResNet stages, a stage pooled two ways), so that
//! one run per batch returns every tensor they read.
//!
//! A [`Network`] is loaded for a set of tensor names: each one that is not a graph output yet is
//! added as one ([`super::proto::add_graph_outputs`]), and one dry run finds every tensor's shape
//! per image. A pass costs about the same whichever tensors it returns, since the whole graph
//! runs either way. On open_nsfw the shared pass gives every tensor the bits of its own pass
//! (the test `shared_pass_equals_separate_passes`); in general ONNX Runtime may fuse nodes
//! differently around a tensor made an output, so with another model a technique reading a
//! tensor downstream of another's could get slightly other bits in a shared pass than alone
//! (its fingerprint is the same either way).
//!
//! [`SharedNetwork`] is a network not loaded yet: techniques that share one hold the same
//! `Arc`, and the first to describe loads it for all of them.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use image::{DynamicImage, RgbImage};
use ndarray::{Array4, ArrayViewD, Axis};
use ort::session::{OutputSelector, RunOptions, Session};
use ort::value::{TensorRef, ValueType};
use rayon::prelude::*;
use serde_json::{Value, json};

use super::{ColourOrder, KIND, Layout, NEAREST, OnnxParams, ResizePolicy, param, proto, runtime};
use crate::{DescriptorError, Result};

/// A loaded model: its session, how images become its input, and the tensors it returns.
pub struct Network {
    /// The parameters of the technique it was loaded for; only the fields that decide the pass
    /// ([`OnnxParams::network_key`]) are read.
    params: OnnxParams,
    path: PathBuf,
    /// The sha256 of the model file as loaded.
    model_sha256: String,
    session: Mutex<Session>,
    /// The model's batch size when its input fixes one.
    fixed_batch: Option<usize>,
    /// The tensors a run returns, each with its shape per image.
    outputs: Vec<(String, Vec<usize>)>,
}

impl std::fmt::Debug for Network {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Network")
            .field("path", &self.path)
            .field("outputs", &self.outputs)
            .finish_non_exhaustive()
    }
}

impl Network {
    /// Reads the model at `path`, checks its sha256 against `params` when they pin one, makes
    /// every tensor of `outputs` a graph output, creates the session and finds each output's
    /// shape per image by one dry run.
    pub(crate) fn load(params: &OnnxParams, path: PathBuf, outputs: &[&str]) -> Result<Self> {
        let model_err = |reason: String| DescriptorError::OnnxModel {
            path: path.clone(),
            reason,
        };
        let bytes = std::fs::read(&path).map_err(|e| model_err(format!("cannot read: {e}")))?;
        let found = super::sha256_hex(&bytes);
        if let Some(expected) = &params.sha256
            && !found.eq_ignore_ascii_case(expected)
        {
            return Err(DescriptorError::OnnxChecksum {
                path,
                expected: expected.to_ascii_lowercase(),
                found,
            });
        }
        let names = proto::graph_names(&bytes)
            .map_err(|e| model_err(format!("not a readable onnx model: {e}")))?;
        let not_found = |what: &'static str, name: &str, candidates: Vec<&str>| {
            DescriptorError::OnnxTensorNotFound {
                path: path.clone(),
                what,
                name: name.to_string(),
                nearest: proto::nearest(name, candidates, NEAREST),
            }
        };
        if !names.inputs.contains(&params.input) {
            return Err(not_found(
                "input",
                &params.input,
                names.inputs.iter().map(String::as_str).collect(),
            ));
        }
        if let Some(missing) = outputs.iter().find(|o| !names.has_tensor(o)) {
            return Err(not_found("tensor", missing, names.tensors()));
        }
        let added: Vec<&str> = outputs
            .iter()
            .copied()
            .filter(|o| !names.outputs.iter().any(|g| g == o))
            .collect();
        let model = if added.is_empty() {
            bytes
        } else {
            proto::add_graph_outputs(&bytes, &added).map_err(|e| {
                model_err(format!("cannot add output `{}`: {e}", added.join("`, `")))
            })?
        };
        // The runtime's own error says how to install it; it is not the model's.
        let env = runtime::environment()?;
        let session = create_session(env, params, &model).map_err(model_err)?;
        drop(model);
        let fixed_batch = check_input(params, &path, &session)?;
        let mut network = Network {
            params: params.clone(),
            path,
            model_sha256: found,
            session: Mutex::new(session),
            fixed_batch,
            outputs: outputs
                .iter()
                .map(|&o| (o.to_owned(), Vec::new()))
                .collect(),
        };
        // One dry run finds the outputs' shapes and whether the model accepts the input.
        let probe = Array4::<f32>::zeros(network.tensor_dims(1));
        let shapes = network.run_raw(probe, |views| {
            Ok(views
                .iter()
                .map(|v| v.shape()[1..].to_vec())
                .collect::<Vec<_>>())
        })?;
        for ((_, shape), found) in network.outputs.iter_mut().zip(shapes) {
            *shape = found;
        }
        Ok(network)
    }

    /// The resolved model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The sha256 of the model file as loaded (lower-case hex).
    pub fn model_sha256(&self) -> &str {
        &self.model_sha256
    }

    /// The position of tensor `name` among the outputs and its shape per image.
    pub(crate) fn output(&self, name: &str) -> Option<(usize, &[usize])> {
        self.outputs
            .iter()
            .position(|(n, _)| n == name)
            .map(|i| (i, self.outputs[i].1.as_slice()))
    }

    pub(crate) fn tensor_dims(&self, n: usize) -> (usize, usize, usize, usize) {
        let (h, w) = (self.params.height as usize, self.params.width as usize);
        match self.params.layout {
            Layout::Nchw => (n, 3, h, w),
            Layout::Nhwc => (n, h, w, 3),
        }
    }

    /// Values per image in the input tensor.
    pub(crate) fn sample_len(&self) -> usize {
        3 * self.params.height as usize * self.params.width as usize
    }

    /// Pre-processes one image into `out` (one sample of the input tensor, in its layout).
    pub fn preprocess_into(&self, image: &DynamicImage, out: &mut [f32]) -> Result<()> {
        let p = &self.params;
        if image.width() == 0 || image.height() == 0 {
            return Err(DescriptorError::Image {
                technique: KIND,
                width: image.width(),
                height: image.height(),
                reason: "the image is empty".into(),
            });
        }
        if out.len() != self.sample_len() {
            return Err(DescriptorError::Dim {
                technique: KIND,
                found: out.len(),
                expected: self.sample_len(),
            });
        }
        let rgb = fit(image.to_rgb8(), p);
        let (w, h) = (p.width as usize, p.height as usize);
        let order: [usize; 3] = match p.colour {
            ColourOrder::Rgb => [0, 1, 2],
            ColourOrder::Bgr => [2, 1, 0],
        };
        let mul: [f32; 3] = std::array::from_fn(|c| p.scale / p.std[c]);
        let add: [f32; 3] = std::array::from_fn(|c| -p.mean[c] / p.std[c]);
        for (i, px) in rgb.pixels().enumerate() {
            for c in 0..3 {
                let v = f32::from(px.0[order[c]]) * mul[c] + add[c];
                let at = match p.layout {
                    Layout::Nchw => c * w * h + i,
                    Layout::Nhwc => i * 3 + c,
                };
                out[at] = v;
            }
        }
        Ok(())
    }

    /// Pre-processes images in parallel into one input tensor.
    pub(crate) fn prepare(&self, images: &[&DynamicImage]) -> Result<Array4<f32>> {
        let mut batch = Array4::<f32>::zeros(self.tensor_dims(images.len()));
        let len = self.sample_len();
        if let Some(data) = batch.as_slice_mut() {
            data.par_chunks_mut(len)
                .zip(images.par_iter())
                .try_for_each(|(out, image)| self.preprocess_into(image, out))?;
        }
        Ok(batch)
    }

    /// Runs one input tensor and hands every output (batch first, in the order the network was
    /// loaded with) to `f`.
    pub(crate) fn run_raw<T>(
        &self,
        batch: Array4<f32>,
        f: impl FnOnce(&[ArrayViewD<'_, f32>]) -> Result<T>,
    ) -> Result<T> {
        let n = batch.shape()[0];
        let batch = match self.fixed_batch {
            Some(k) if n < k => {
                let mut padded = Array4::<f32>::zeros(self.tensor_dims(k));
                padded
                    .slice_mut(ndarray::s![..n, .., .., ..])
                    .assign(&batch);
                padded
            }
            _ => batch,
        };
        let fail = |reason: String| DescriptorError::OnnxInference {
            path: self.path.clone(),
            reason,
        };
        let tensor = TensorRef::from_array_view(batch.view()).map_err(|e| fail(e.to_string()))?;
        let selector = self
            .outputs
            .iter()
            .fold(OutputSelector::no_default(), |s, (name, _)| {
                s.with(name.as_str())
            });
        let options = RunOptions::new()
            .map_err(|e| fail(e.to_string()))?
            .with_outputs(selector);
        let mut session = self.session.lock().unwrap_or_else(|p| p.into_inner());
        let values = session
            .run_with_options(ort::inputs![self.params.input.as_str() => tensor], &options)
            .map_err(|e| fail(e.to_string()))?;
        let mut views = Vec::with_capacity(self.outputs.len());
        for (name, _) in &self.outputs {
            let value = values
                .get(name.as_str())
                .ok_or_else(|| fail(format!("no output `{name}`")))?;
            let view = value
                .try_extract_array::<f32>()
                .map_err(|e| fail(format!("output `{name}`: {e}")))?;
            if view.ndim() == 0 || view.shape()[0] < n {
                return Err(fail(format!(
                    "output `{name}` has shape {:?} for a batch of {n}",
                    view.shape()
                )));
            }
            views.push(view.slice_axis_move(Axis(0), (0..n).into()));
        }
        f(&views)
    }

    /// Runs a prepared tensor and hands its outputs to `f` once each has the shape per image
    /// the dry run found.
    pub(crate) fn infer_with<T>(
        &self,
        batch: Array4<f32>,
        f: impl FnOnce(&[ArrayViewD<'_, f32>]) -> Result<T>,
    ) -> Result<T> {
        self.run_raw(batch, |views| {
            for ((name, expected), view) in self.outputs.iter().zip(views) {
                let got = &view.shape()[1..];
                if got != expected.as_slice() {
                    return Err(DescriptorError::OnnxInference {
                        path: self.path.clone(),
                        reason: format!(
                            "output `{name}` has shape {got:?} per image, expected {expected:?}"
                        ),
                    });
                }
            }
            f(views)
        })
    }

    /// Runs `n` images in batches: `sink(start, batch)` gets each prepared batch (images
    /// `start..`) while the next is loaded and pre-processed in parallel.
    pub(crate) fn run_all<E>(
        &self,
        n: usize,
        load: impl Fn(usize) -> std::result::Result<DynamicImage, E> + Sync,
        mut sink: impl FnMut(usize, Array4<f32>) -> Result<()> + Send,
    ) -> std::result::Result<(), E>
    where
        E: From<DescriptorError> + Send,
    {
        let bs = self.params.batch_size;
        let prepare = |start: usize| -> std::result::Result<Array4<f32>, E> {
            let end = (start + bs).min(n);
            let images: Vec<DynamicImage> = (start..end)
                .into_par_iter()
                .map(&load)
                .collect::<std::result::Result<_, E>>()?;
            let refs: Vec<&DynamicImage> = images.iter().collect();
            Ok(self.prepare(&refs)?)
        };
        if n == 0 {
            return Ok(());
        }
        let mut next = prepare(0)?;
        let mut start = 0;
        while start < n {
            let cur = next;
            let after = start + bs;
            let (done, prepared) =
                rayon::join(|| sink(start, cur), || (after < n).then(|| prepare(after)));
            done?;
            match prepared {
                Some(p) => next = p?,
                None => break,
            }
            start = after;
        }
        Ok(())
    }
}

/// The session of `model` with the parameters' threading.
fn create_session(
    env: &ort::environment::Environment,
    params: &OnnxParams,
    model: &[u8],
) -> std::result::Result<Session, String> {
    let ort_err = |e: &dyn std::fmt::Display| format!("onnx runtime: {e}");
    let mut builder = Session::builder(env).map_err(|e| ort_err(&e))?;
    if params.intra_threads > 0 {
        builder = builder
            .with_intra_threads(params.intra_threads)
            .map_err(|e| ort_err(&e))?;
    }
    if let Some(spinning) = params.intra_spinning {
        builder = builder
            .with_intra_op_spinning(spinning)
            .map_err(|e| ort_err(&e))?;
    }
    builder.commit_from_memory(model).map_err(|e| ort_err(&e))
}

/// Checks the session's image input against the parameters; the batch size the model fixes, if
/// it fixes one.
fn check_input(params: &OnnxParams, path: &Path, session: &Session) -> Result<Option<usize>> {
    let declared = session
        .inputs()
        .iter()
        .find(|i| i.name() == params.input)
        .map(|i| i.dtype().clone());
    let shape: Vec<i64> = match declared {
        Some(ValueType::Tensor { shape, .. }) => shape.to_vec(),
        Some(other) => {
            return Err(DescriptorError::OnnxModel {
                path: path.to_owned(),
                reason: format!("input `{}` is a {other}, not a tensor", params.input),
            });
        }
        None => {
            let inputs: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
            return Err(DescriptorError::OnnxTensorNotFound {
                path: path.to_owned(),
                what: "input",
                name: params.input.clone(),
                nearest: proto::nearest(&params.input, inputs, NEAREST),
            });
        }
    };
    let configured = params.input_shape(None);
    let fits = shape.len() == 4
        && shape
            .iter()
            .zip(&configured)
            .skip(1)
            .all(|(&m, &c)| m < 0 || m == c);
    if !fits {
        return Err(DescriptorError::OnnxInputShape {
            path: path.to_owned(),
            name: params.input.clone(),
            model: shape,
            configured,
        });
    }
    let fixed_batch = (shape[0] > 0).then_some(shape[0] as usize);
    if let Some(k) = fixed_batch
        && k != params.batch_size
    {
        return Err(param(
            "batch_size",
            format!(
                "the model's input `{}` takes batches of exactly {k}",
                params.input
            ),
        ));
    }
    Ok(fixed_batch)
}

/// A network that techniques share, loaded by the first of them that describes: the tensors
/// every one of them reads come out of one run.
pub struct SharedNetwork {
    /// The parameters of the first technique (the others' pass fields are equal).
    params: OnnxParams,
    /// The tensors the sharing techniques read, each once, in the order they joined.
    outputs: Vec<String>,
    loaded: Mutex<Option<Arc<Network>>>,
}

impl std::fmt::Debug for SharedNetwork {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SharedNetwork")
            .field("model", &self.params.model)
            .field("outputs", &self.outputs)
            .finish_non_exhaustive()
    }
}

impl SharedNetwork {
    /// A network for techniques whose parameters all have the same
    /// [`network_key`](OnnxParams::network_key) as `params`, returning `outputs`.
    pub(crate) fn new(params: OnnxParams, outputs: Vec<String>) -> Self {
        SharedNetwork {
            params,
            outputs,
            loaded: Mutex::new(None),
        }
    }

    /// The tensors one run returns.
    pub fn outputs(&self) -> &[String] {
        &self.outputs
    }

    /// The loaded network, loading it on the first call (a failed load is tried again next
    /// time, so its error reaches every caller).
    pub(crate) fn get(&self) -> Result<Arc<Network>> {
        let mut loaded = self.loaded.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(network) = loaded.as_ref() {
            return Ok(Arc::clone(network));
        }
        let path = super::resolve_model_path(&self.params.model)?;
        let outputs: Vec<&str> = self.outputs.iter().map(String::as_str).collect();
        let network = Arc::new(Network::load(&self.params, path, &outputs)?);
        *loaded = Some(Arc::clone(&network));
        Ok(network)
    }
}

impl OnnxParams {
    /// What decides a network pass, so that techniques with equal keys can share one: the
    /// model (its file and sha256, `found_sha256` for an unpinned one), the input tensor and
    /// its pre-processing, the batch size and the threading. The tensor read and how it is
    /// pooled stay out.
    pub fn network_key(&self, found_sha256: Option<&str>) -> Value {
        json!({
            "model": self.model,
            "sha256": self.sha256.as_deref().or(found_sha256),
            "input": self.input,
            "layout": self.layout,
            "width": self.width,
            "height": self.height,
            "resize": self.resize,
            "resize_shorter": self.resize_shorter,
            "colour": self.colour,
            "scale": self.scale,
            "mean": self.mean,
            "std": self.std,
            "batch_size": self.batch_size,
            "intra_threads": self.intra_threads,
            "intra_spinning": self.intra_spinning,
        })
    }
}

/// Brings an image to the network's input size by the parameters' resize policy: one SIMD
/// bilinear convolution (`fast_image_resize`, PIL's `BILINEAR`: the kernel widened by the
/// scale when shrinking) of the part of the image the centre crop keeps, straight to the
/// input size. An image already at the intermediate size is only cropped.
fn fit(rgb: RgbImage, p: &OnnxParams) -> RgbImage {
    use fast_image_resize::{FilterType as Filter, PixelType, ResizeAlg, ResizeOptions, Resizer};
    let (w, h) = (p.width, p.height);
    let (iw, ih) = rgb.dimensions();
    let (nw, nh) = match (p.resize, p.resize_shorter) {
        (ResizePolicy::ShorterSideCrop, Some(shorter)) => {
            let scale = f64::from(shorter) / f64::from(iw.min(ih));
            let side = |v: u32| ((f64::from(v) * scale).round() as u32).max(shorter);
            if iw <= ih {
                (shorter, side(ih))
            } else {
                (side(iw), shorter)
            }
        }
        _ => (w, h),
    };
    // The crop's corner in the intermediate image.
    let (x, y) = ((nw - w) / 2, (nh - h) / 2);
    if (nw, nh) == (iw, ih) {
        return if (w, h) == (iw, ih) {
            rgb
        } else {
            image::imageops::crop_imm(&rgb, x, y, w, h).to_image()
        };
    }
    let (sx, sy) = (f64::from(iw) / f64::from(nw), f64::from(ih) / f64::from(nh));
    let options = ResizeOptions::new()
        .resize_alg(ResizeAlg::Convolution(Filter::Bilinear))
        .crop(
            f64::from(x) * sx,
            f64::from(y) * sy,
            f64::from(w) * sx,
            f64::from(h) * sy,
        );
    let src =
        fast_image_resize::images::Image::from_vec_u8(iw, ih, rgb.into_raw(), PixelType::U8x3)
            .expect("an RgbImage's buffer holds its pixels");
    let mut dst = fast_image_resize::images::Image::new(w, h, PixelType::U8x3);
    Resizer::new()
        .resize(&src, &mut dst, &options)
        .expect("source and destination are both RGB8 and non-empty");
    RgbImage::from_raw(w, h, dst.into_vec()).expect("the destination holds w x h RGB pixels")
}
