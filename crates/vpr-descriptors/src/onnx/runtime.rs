//! Loading the ONNX Runtime shared library, once per process, from the path the program names.
//!
//! The library is loaded at run time (`ort`'s `load-dynamic`) from the file given to
//! [`use_library`]; where to look for it (`$ORT_DYLIB_PATH`, the toolkit's cache with
//! [`in_cache`]) is the program's decision, not this crate's. Nothing is loaded until the first
//! ONNX technique needs it. ONNX Runtime allows one environment per process, so the first
//! successful load is kept in a [`OnceLock`] and shared by every session; a failed load is not
//! remembered, so it is retried (and reported) next time.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::environment::Environment;

use crate::{DescriptorError, Result};

/// The ONNX Runtime version `cargo xtask setup` installs.
pub const ORT_VERSION: &str = "1.31.1";

static ENV: OnceLock<Environment> = OnceLock::new();
static INIT: Mutex<()> = Mutex::new(());
static LIBRARY: OnceLock<PathBuf> = OnceLock::new();

/// Names the ONNX Runtime library the ONNX techniques load when they first run; nothing is
/// loaded now. A process holds one runtime, so the first call decides: naming another file
/// later is an error, naming the same one again is not.
pub fn use_library(path: impl Into<PathBuf>) -> Result<()> {
    let path = path.into();
    let chosen = LIBRARY.get_or_init(|| path.clone());
    if *chosen == path {
        Ok(())
    } else {
        Err(DescriptorError::OnnxRuntime {
            reason: format!(
                "this process uses {} already, not {}",
                chosen.display(),
                path.display()
            ),
        })
    }
}

/// The library [`use_library`] named, if it was called.
pub fn library() -> Option<&'static Path> {
    LIBRARY.get().map(PathBuf::as_path)
}

/// Where `cargo xtask setup` puts the library under the toolkit's cache folder `cache`
/// (`<cache>/onnxruntime-1.31.1/libonnxruntime.so.1.31.1` on Linux).
pub fn in_cache(cache: &Path) -> PathBuf {
    let name = if cfg!(target_os = "macos") {
        format!("libonnxruntime.{ORT_VERSION}.dylib")
    } else if cfg!(windows) {
        "onnxruntime.dll".to_string()
    } else {
        format!("libonnxruntime.so.{ORT_VERSION}")
    };
    cache.join(format!("onnxruntime-{ORT_VERSION}")).join(name)
}

/// The toolkit's cache folder: `$VPR_CACHE`, else `$XDG_CACHE_HOME/vpr-toolkit`, else
/// `~/.cache/vpr-toolkit` (as `cargo xtask setup` decides it). `None` without a home folder.
pub fn cache_dir() -> Option<PathBuf> {
    let var = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    var("VPR_CACHE")
        .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("vpr-toolkit")))
        .or_else(|| var("HOME").map(|h| h.join(".cache").join("vpr-toolkit")))
}

fn how_to_fix() -> &'static str {
    "run `cargo xtask setup` (it installs onnx runtime into the cache and writes env.sh), \
     or set ORT_DYLIB_PATH to a libonnxruntime of version 1.31"
}

/// Checks that `path` names a readable file before handing it to the dynamic loader, so a
/// wrong path gets an error that says what to do.
pub fn check_library(path: &Path) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() => Ok(()),
        Ok(_) => Err(DescriptorError::OnnxRuntime {
            reason: format!("{} is not a file; {}", path.display(), how_to_fix()),
        }),
        Err(e) => Err(DescriptorError::OnnxRuntime {
            reason: format!("cannot read {}: {e}; {}", path.display(), how_to_fix()),
        }),
    }
}

/// The process's ONNX Runtime environment, loading the library on first use; an error (saying
/// what a user of the program can do) when the program named none with [`use_library`].
pub fn environment() -> Result<&'static Environment> {
    if let Some(env) = ENV.get() {
        return Ok(env);
    }
    let _guard = INIT.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(env) = ENV.get() {
        return Ok(env);
    }
    let path = library().ok_or_else(|| DescriptorError::OnnxRuntime {
        reason: format!(
            "no onnx runtime library was found for this program; {}",
            how_to_fix()
        ),
    })?;
    check_library(path)?;
    let builder = ort::init_from(path).map_err(|e| DescriptorError::OnnxRuntime {
        reason: format!("cannot load {}: {e}; {}", path.display(), how_to_fix()),
    })?;
    let env =
        builder
            .with_name("vpr-toolkit")
            .build()
            .map_err(|e| DescriptorError::OnnxRuntime {
                reason: format!("cannot create an environment from {}: {e}", path.display()),
            })?;
    Ok(ENV.get_or_init(|| env))
}
