//! The exported classifier: PCA, MLP weights and configuration in one safetensors file, and a
//! pure-Rust forward pass that needs no libtorch.

use std::collections::HashMap;
use std::path::Path;

use ndarray::{Array1, Array2, ArrayView1, ArrayView2};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::pca::Pca;
use crate::{ClassifierError, Result};

/// Version of the model file layout.
const FORMAT: u32 = 1;

/// The safetensors metadata key holding the format and configuration.
const METADATA_KEY: &str = "vpr-classifier";

/// Which way the difference vector is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Difference {
    /// z_q − z_r, as the paper writes it.
    #[default]
    QueryMinusRef,
    /// z_r − z_q, as the authors' code computes it.
    RefMinusQuery,
}

/// What a model was trained for and how it is shaped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The base technique's name.
    pub base: String,
    /// The candidates, in output order.
    pub candidates: Vec<String>,
    /// Whether the network has an extra last output for "no candidate localises the query".
    pub none_class: bool,
    /// Widths of the hidden layers.
    pub hidden: Vec<usize>,
    /// Dropout used in training (the forward pass at prediction ignores it).
    pub dropout: f64,
    /// The difference vector's sign.
    pub difference: Difference,
}

/// A dense layer: `y = W x + b`.
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    /// Weights (out × in), as PyTorch's `nn.Linear` stores them.
    pub weight: Array2<f32>,
    /// Bias (out).
    pub bias: Array1<f32>,
}

/// PCA followed by the MLP: from two base descriptors to one score per output.
#[derive(Debug, Clone, PartialEq)]
pub struct Classifier {
    /// The training configuration.
    pub config: ModelConfig,
    /// The base descriptors' PCA.
    pub pca: Pca,
    /// Hidden layers (ReLU after each), then the output layer.
    pub layers: Vec<Layer>,
}

impl Classifier {
    /// Checks that the layers chain from the PCA's output to one logit per output.
    pub fn new(config: ModelConfig, pca: Pca, layers: Vec<Layer>) -> Result<Self> {
        let mut width = pca.output_dim();
        let outputs = config.candidates.len() + usize::from(config.none_class);
        for (i, l) in layers.iter().enumerate() {
            if l.weight.ncols() != width || l.bias.len() != l.weight.nrows() {
                return Err(ClassifierError::Config {
                    param: "layers",
                    reason: format!(
                        "layer {i} is {:?} with bias {}, input {width}",
                        l.weight.dim(),
                        l.bias.len()
                    ),
                });
            }
            width = l.weight.nrows();
        }
        if layers.len() != config.hidden.len() + 1 || width != outputs {
            return Err(ClassifierError::Config {
                param: "layers",
                reason: format!(
                    "{} layers ending in {width} outputs, expected {} and {outputs}",
                    layers.len(),
                    config.hidden.len() + 1
                ),
            });
        }
        Ok(Classifier {
            config,
            pca,
            layers,
        })
    }

    /// The feature vector of a query and a reference's base descriptors: the PCA-projected
    /// difference, with the configured sign.
    pub fn features(
        &self,
        query: ArrayView1<'_, f32>,
        reference: ArrayView1<'_, f32>,
    ) -> Result<Array1<f32>> {
        for v in [query, reference] {
            if v.len() != self.pca.input_dim() {
                return Err(ClassifierError::Dim {
                    expected: self.pca.input_dim(),
                    found: v.len(),
                });
            }
        }
        Ok(match self.config.difference {
            Difference::QueryMinusRef => self.pca.transform_difference(query, reference),
            Difference::RefMinusQuery => self.pca.transform_difference(reference, query),
        })
    }

    /// The network's logits for one feature vector.
    pub fn logits(&self, features: ArrayView1<'_, f32>) -> Array1<f32> {
        let mut x = features.to_owned();
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.weight.dot(&x) + &layer.bias;
            if i + 1 < self.layers.len() {
                x.mapv_inplace(|v| v.max(0.0));
            }
        }
        x
    }

    /// Logits of many feature rows at once (n × outputs).
    pub fn logits_batch(&self, features: ArrayView2<'_, f32>) -> Array2<f32> {
        let mut x = features.to_owned();
        for (i, layer) in self.layers.iter().enumerate() {
            x = x.dot(&layer.weight.t()) + &layer.bias;
            if i + 1 < self.layers.len() {
                x.mapv_inplace(|v| v.max(0.0));
            }
        }
        x
    }

    /// The candidate with the highest output (the "none" output, if any, is not a choice: some
    /// technique must run); ties go to the earlier candidate.
    pub fn choose(&self, logits: ArrayView1<'_, f32>) -> usize {
        let n = self.config.candidates.len().min(logits.len());
        vpr_fusion::argmax(logits.slice(ndarray::s![..n])).unwrap_or(0)
    }

    /// [`Classifier::choose`] and the probability the network gives its choice (the sigmoid of
    /// its output): how sure the classifier is that fusing that candidate localises the query.
    pub fn choose_with_confidence(&self, logits: ArrayView1<'_, f32>) -> (usize, f32) {
        let c = self.choose(logits);
        let logit = logits.get(c).copied().unwrap_or(f32::NEG_INFINITY);
        (c, 1.0 / (1.0 + (-logit).exp()))
    }

    /// The chosen candidate for a query and its top-1 reference.
    pub fn predict(
        &self,
        query: ArrayView1<'_, f32>,
        reference: ArrayView1<'_, f32>,
    ) -> Result<usize> {
        let f = self.features(query, reference)?;
        Ok(self.choose(self.logits(f.view()).view()))
    }

    /// Checks that this model was trained for `base` and `candidates`, in that order.
    pub fn check_techniques(&self, path: &Path, base: &str, candidates: &[String]) -> Result<()> {
        if self.config.base != base || self.config.candidates != candidates {
            return Err(ClassifierError::TechniqueSet {
                path: path.to_owned(),
                base: base.to_owned(),
                expected: candidates.to_vec(),
                found_base: self.config.base.clone(),
                found: self.config.candidates.clone(),
            });
        }
        Ok(())
    }

    /// The model as safetensors bytes: tensors `pca.mean`, `pca.components`, `pca.variances`,
    /// `layers.{i}.weight`, `layers.{i}.bias` (f32, little-endian) and, in the metadata entry
    /// `vpr-classifier`, the format version and the configuration as JSON.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = vec![
            (
                "pca.mean".into(),
                vec![self.pca.mean.len()],
                le_bytes(self.pca.mean.iter()),
            ),
            (
                "pca.components".into(),
                self.pca.components.shape().to_vec(),
                le_bytes(self.pca.components.iter()),
            ),
            (
                "pca.variances".into(),
                vec![self.pca.variances.len()],
                le_bytes(self.pca.variances.iter()),
            ),
        ];
        for (i, l) in self.layers.iter().enumerate() {
            tensors.push((
                format!("layers.{i}.weight"),
                l.weight.shape().to_vec(),
                le_bytes(l.weight.iter()),
            ));
            tensors.push((
                format!("layers.{i}.bias"),
                vec![l.bias.len()],
                le_bytes(l.bias.iter()),
            ));
        }
        let views = tensors
            .iter()
            .map(|(name, shape, bytes)| {
                TensorView::new(Dtype::F32, shape.clone(), bytes).map(|v| (name.clone(), v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| ClassifierError::Config {
                param: "tensors",
                reason: e.to_string(),
            })?;
        // One metadata entry only: safetensors keeps metadata in a HashMap, whose order would
        // otherwise make the same model serialise to different bytes.
        let header =
            serde_json::to_string(&serde_json::json!({ "format": FORMAT, "config": self.config }))
                .map_err(|e| ClassifierError::Config {
                    param: "config",
                    reason: e.to_string(),
                })?;
        let metadata = HashMap::from([(METADATA_KEY.to_owned(), header)]);
        safetensors::serialize(views, Some(metadata)).map_err(|e| ClassifierError::Config {
            param: "tensors",
            reason: e.to_string(),
        })
    }

    /// Reads a model from safetensors bytes; `path` names the file in errors.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        let bad = |reason: String| ClassifierError::Model {
            path: path.to_owned(),
            reason,
        };
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        #[derive(Deserialize)]
        struct Header {
            format: u32,
            config: ModelConfig,
        }
        let Some(json) = meta.get(METADATA_KEY) else {
            return Err(bad(format!(
                "no `{METADATA_KEY}` metadata (not a model saved by vpr)"
            )));
        };
        let header: Header = serde_json::from_str(json)
            .map_err(|e| bad(format!("metadata `{METADATA_KEY}`: {e}")))?;
        if header.format != FORMAT {
            return Err(bad(format!("format {}, expected {FORMAT}", header.format)));
        }
        let config = header.config;
        let st = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
        let tensor = |name: &str| -> Result<(Vec<usize>, Vec<f32>)> {
            let t = st
                .tensor(name)
                .map_err(|_| bad(format!("tensor `{name}` is missing")))?;
            if t.dtype() != Dtype::F32 {
                return Err(bad(format!(
                    "tensor `{name}` is {:?}, expected F32",
                    t.dtype()
                )));
            }
            let values = t
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            Ok((t.shape().to_vec(), values))
        };
        let vector = |name: &str| -> Result<Array1<f32>> {
            match tensor(name)? {
                (shape, v) if shape.len() == 1 => Ok(Array1::from(v)),
                (shape, _) => Err(bad(format!(
                    "tensor `{name}` has shape {shape:?}, expected 1-D"
                ))),
            }
        };
        let matrix = |name: &str| -> Result<Array2<f32>> {
            match tensor(name)? {
                (shape, v) if shape.len() == 2 => {
                    Array2::from_shape_vec((shape[0], shape[1]), v).map_err(|e| bad(e.to_string()))
                }
                (shape, _) => Err(bad(format!(
                    "tensor `{name}` has shape {shape:?}, expected 2-D"
                ))),
            }
        };
        let pca = Pca {
            mean: vector("pca.mean")?,
            components: matrix("pca.components")?,
            variances: vector("pca.variances")?,
        };
        if pca.components.ncols() != pca.mean.len() || pca.variances.len() != pca.components.nrows()
        {
            return Err(bad("PCA tensors do not fit each other".into()));
        }
        let layers = (0..config.hidden.len() + 1)
            .map(|i| {
                Ok(Layer {
                    weight: matrix(&format!("layers.{i}.weight"))?,
                    bias: vector(&format!("layers.{i}.bias"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Classifier::new(config, pca, layers).map_err(|e| bad(e.to_string()))
    }
}

fn le_bytes<'a>(values: impl Iterator<Item = &'a f32>) -> Vec<u8> {
    values.flat_map(|v| v.to_le_bytes()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    fn tiny() -> Classifier {
        let pca = Pca {
            mean: array![1.0, 1.0, 1.0],
            components: array![[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            variances: array![2.0, 1.0],
        };
        let config = ModelConfig {
            base: "b".into(),
            candidates: vec!["x".into(), "y".into()],
            none_class: true,
            hidden: vec![2],
            dropout: 0.1,
            difference: Difference::QueryMinusRef,
        };
        let layers = vec![
            Layer {
                weight: array![[1.0, 0.0], [0.0, -1.0]],
                bias: array![0.0, 0.5],
            },
            Layer {
                weight: array![[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]],
                bias: array![0.0, 0.1, -5.0],
            },
        ];
        Classifier::new(config, pca, layers).unwrap()
    }

    #[test]
    fn forward_by_hand() {
        let c = tiny();
        // q − r = (2, 9, −1) → PCA (2, −1) → hidden relu(2, 1.5) → (2, 1.6, −1.5).
        let f = c
            .features(array![3.0, 9.0, 0.0].view(), array![1.0, 0.0, 1.0].view())
            .unwrap();
        assert_eq!(f, array![2.0, -1.0]);
        let l = c.logits(f.view());
        assert!(
            (l[0] - 2.0).abs() < 1e-6 && (l[1] - 1.6).abs() < 1e-6 && (l[2] + 1.5).abs() < 1e-6
        );
        assert_eq!(c.choose(l.view()), 0);
        assert_eq!(
            c.logits_batch(f.view().insert_axis(ndarray::Axis(0)))
                .row(0),
            l
        );
    }

    #[test]
    fn safetensors_round_trip_and_corrupt_files() {
        let c = tiny();
        let bytes = c.to_bytes().unwrap();
        let p = Path::new("m.safetensors");
        assert_eq!(Classifier::from_bytes(p, &bytes).unwrap(), c);
        let msg = Classifier::from_bytes(p, &bytes[..bytes.len() / 2])
            .unwrap_err()
            .to_string();
        assert!(
            msg.starts_with("m.safetensors: not a valid model file"),
            "{msg}"
        );
        let msg = Classifier::from_bytes(p, b"not a model")
            .unwrap_err()
            .to_string();
        assert!(
            msg.starts_with("m.safetensors: not a valid model file"),
            "{msg}"
        );
        let msg = c
            .check_techniques(p, "b", &["y".into(), "x".into()])
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("trained for base `b` with candidates [\"x\", \"y\"]"),
            "{msg}"
        );
    }
}
