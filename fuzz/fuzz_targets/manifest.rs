//! Manifests (TOML): dataset and technique lists, and experiments validated against the
//! project's own `data-manifests/`.
#![no_main]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use vpr_project::manifest::{parse_datasets, parse_techniques};
use vpr_project::{ExperimentParams, Manifests};

fn repo() -> &'static Manifests {
    static M: OnceLock<Manifests> = OnceLock::new();
    M.get_or_init(|| {
        Manifests::read(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests"))
            .expect("the project's manifests parse")
    })
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let p = Path::new("m.toml");
    let datasets = parse_datasets(p, text);
    let techniques = parse_techniques(p, text);
    if let (Ok(d), Ok(t)) = (datasets, techniques) {
        let _ = Manifests::from_entries(p, d, t);
    }
    if let Ok(params) = ExperimentParams::from_toml(p, text)
        && let Ok(e) = repo().validate(PathBuf::from("m.toml"), params)
    {
        let _ = e.techniques();
        let _ = e.missing_datasets(Path::new("/nonexistent"));
    }
});
