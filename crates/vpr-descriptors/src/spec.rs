//! Technique specifications: which implementation runs, with its unchecked parameters, as one
//! typed value deserialised once from a manifest entry (`kind = "hog"` beside its parameters).
//!
//! A [`TechniqueSpec`] is what a manifest says; checking it (`validate` of each kind's
//! parameters) gives the technique, and [`TechniqueSpec::learns`] says what it must first
//! learn from training images. Code that needs to treat kinds differently matches on this enum,
//! never on the kind's name.

use serde::{Deserialize, Serialize};

use crate::cohog::CoHogParams;
use crate::densevlad::DenseVladParams;
use crate::hog::HogParams;
#[cfg(feature = "onnx")]
use crate::onnx::OnnxParams;
use crate::sad::SadParams;

/// A technique as a manifest specifies it: the kind (the `kind` field) and its parameters.
///
/// ```
/// use vpr_descriptors::spec::{Learns, TechniqueSpec};
///
/// let spec: TechniqueSpec = serde_json::from_str(r#"{ "kind": "densevlad", "pca_dims": 0 }"#)?;
/// assert!(matches!(spec, TechniqueSpec::DenseVlad(ref p) if p.pca_dims == 0));
/// assert_eq!(spec.learns(), Learns { vocabulary: true, whitening: false });
/// # Ok::<(), serde_json::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind")]
pub enum TechniqueSpec {
    /// Sum of absolute differences of patch-normalised thumbnails.
    #[serde(rename = "sad")]
    Sad(SadParams),
    /// OpenCV's HOG descriptor.
    #[serde(rename = "hog")]
    Hog(HogParams),
    /// CoHOG: HOG over entropy-selected regions.
    #[serde(rename = "cohog")]
    CoHog(CoHogParams),
    /// DenseVLAD: dense RootSIFT aggregated on a learned vocabulary, PCA-whitened.
    #[serde(rename = "densevlad")]
    DenseVlad(DenseVladParams),
    /// A network run by ONNX Runtime.
    #[cfg(feature = "onnx")]
    #[serde(rename = "onnx")]
    Onnx(OnnxParams),
    /// No descriptors: a similarity matrix VPR-Bench stored, which the caller locates.
    #[serde(rename = "vpr-bench-precomputed")]
    VprBenchPrecomputed(PrecomputedParams),
}

/// Where VPR-Bench keeps a precomputed matrix: `<dataset>/<folder>/` of its
/// `precomputed_matches`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrecomputedParams {
    /// VPR-Bench's dataset folder name.
    pub dataset: String,
    /// VPR-Bench's technique folder name.
    pub folder: String,
}

/// What a technique learns from training images before it can describe any.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Learns {
    /// A vocabulary of local features (DenseVLAD's, an ONNX `vlad` pooling's).
    pub vocabulary: bool,
    /// A PCA-whitening of its rows (DenseVLAD with `pca_dims > 0`, ONNX `pca_whiten`).
    pub whitening: bool,
}

impl Learns {
    /// Whether anything is learned.
    pub fn any(self) -> bool {
        self.vocabulary || self.whitening
    }
}

impl TechniqueSpec {
    /// What the technique learns from training images.
    pub fn learns(&self) -> Learns {
        match self {
            TechniqueSpec::DenseVlad(p) => p.learns(),
            #[cfg(feature = "onnx")]
            TechniqueSpec::Onnx(p) => p.learns(),
            TechniqueSpec::Sad(_)
            | TechniqueSpec::Hog(_)
            | TechniqueSpec::CoHog(_)
            | TechniqueSpec::VprBenchPrecomputed(_) => Learns::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(json: &str) -> TechniqueSpec {
        serde_json::from_str(json).expect("a valid spec")
    }

    #[test]
    fn each_kind_deserialises_to_its_variant_with_defaults() {
        assert_eq!(
            spec(r#"{"kind": "sad"}"#),
            TechniqueSpec::Sad(SadParams::default())
        );
        assert_eq!(
            spec(r#"{"kind": "hog"}"#),
            TechniqueSpec::Hog(HogParams::default())
        );
        assert_eq!(
            spec(r#"{"kind": "cohog"}"#),
            TechniqueSpec::CoHog(CoHogParams::default())
        );
        assert_eq!(
            spec(r#"{"kind": "densevlad"}"#),
            TechniqueSpec::DenseVlad(DenseVladParams::default())
        );
        assert_eq!(
            spec(r#"{"kind": "vpr-bench-precomputed", "dataset": "d", "folder": "f"}"#),
            TechniqueSpec::VprBenchPrecomputed(PrecomputedParams {
                dataset: "d".into(),
                folder: "f".into()
            })
        );
    }

    #[test]
    fn unknown_parameters_and_kinds_are_refused_by_name() {
        let e = serde_json::from_str::<TechniqueSpec>(r#"{"kind": "sad", "colour": 1}"#)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("unknown field `colour`"), "{e}");
        let e = serde_json::from_str::<TechniqueSpec>(r#"{"kind": "sift"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("unknown variant `sift`"), "{e}");
    }

    #[test]
    fn learns_follows_the_parameters() {
        assert!(!spec(r#"{"kind": "hog"}"#).learns().any());
        assert_eq!(
            spec(r#"{"kind": "densevlad", "pca_dims": 0}"#).learns(),
            Learns {
                vocabulary: true,
                whitening: false
            }
        );
        assert_eq!(
            spec(r#"{"kind": "densevlad"}"#).learns(),
            Learns {
                vocabulary: true,
                whitening: true
            }
        );
    }

    #[cfg(feature = "onnx")]
    #[test]
    fn an_onnx_spec_learns_what_its_pooling_and_whitening_need() {
        let vlad = spec(
            r#"{"kind": "onnx", "model": "m.onnx", "input": "x", "width": 224, "height": 224, "output": "y", "pooling": "vlad"}"#,
        );
        assert_eq!(
            vlad.learns(),
            Learns {
                vocabulary: true,
                whitening: false
            }
        );
        let plain = spec(
            r#"{"kind": "onnx", "model": "m.onnx", "input": "x", "width": 224, "height": 224, "output": "y"}"#,
        );
        assert!(!plain.learns().any());
    }
}
