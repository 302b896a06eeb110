//! The manifests `Technique.from_manifest` and `Localizer` read: a folder given, else
//! `$VPR_MANIFESTS`, else the toolkit's own technique entries, built into the module so that an
//! installed wheel has them without the source tree.

use std::path::{Path, PathBuf};

use vpr_project::Manifests;
use vpr_project::manifest::parse_techniques;

use crate::error::Result;

/// The toolkit's technique manifests as this module was built with them: their names (as the
/// entries' `manifest`, in messages) and text.
const BUILT_IN: &[(&str, &str)] = &[
    (
        "techniques.toml",
        include_str!("../../../data-manifests/techniques.toml"),
    ),
    (
        "techniques-onnx.toml",
        include_str!("../../../data-manifests/techniques-onnx.toml"),
    ),
    (
        "techniques-paper.toml",
        include_str!("../../../data-manifests/techniques-paper.toml"),
    ),
];

/// Where the built-in manifests say they come from.
const BUILT_IN_DIR: &str = "<vpr_toolkit's built-in manifests>";

/// The manifests in `dir`, else in `$VPR_MANIFESTS`, else the built-in technique entries.
pub fn read(dir: Option<&Path>) -> Result<Manifests> {
    let from_env = std::env::var_os("VPR_MANIFESTS")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from);
    if let Some(dir) = dir.map(Path::to_owned).or(from_env) {
        return Ok(Manifests::read(&dir)?);
    }
    let mut techniques = Vec::new();
    for (name, text) in BUILT_IN {
        techniques.extend(parse_techniques(&Path::new(BUILT_IN_DIR).join(name), text)?);
    }
    Ok(Manifests::from_entries(
        Path::new(BUILT_IN_DIR),
        Vec::new(),
        techniques,
    )?)
}
