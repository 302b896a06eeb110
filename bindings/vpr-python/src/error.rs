//! The libraries' errors as Python exceptions: a file that cannot be read is an `OSError` (its
//! `FileNotFoundError` or `PermissionError` subclass where the system says so), everything else
//! a `ValueError`; the message is the library's, with the errors under it.

use std::io;

use pyo3::PyErr;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyPermissionError, PyValueError};

/// A library error on its way to Python: which exception, and its message.
#[derive(Debug)]
pub struct Error {
    /// The operating system's error kind for an `OSError`, `None` for a `ValueError`.
    os: Option<io::ErrorKind>,
    message: String,
}

/// What the bindings' functions return before pyo3 raises it.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// A `ValueError` with `message`.
    pub fn value(message: impl Into<String>) -> Self {
        Error {
            os: None,
            message: message.into(),
        }
    }

    /// An `OSError` of `kind` with `message`.
    pub fn os(kind: io::ErrorKind, message: impl Into<String>) -> Self {
        Error {
            os: Some(kind),
            message: message.into(),
        }
    }

    /// This error's message as an `OSError` of `kind`.
    pub fn into_os(self, kind: io::ErrorKind) -> Self {
        Error {
            os: Some(kind),
            ..self
        }
    }

    /// The error `e`, an `OSError` when `os` gives a kind. The message is `e`'s and that of
    /// every source under it, as `anyhow` prints a chain (`a: b: c`), leaving out a source whose
    /// text the message already holds.
    fn chained(os: Option<io::ErrorKind>, e: &(dyn std::error::Error + 'static)) -> Self {
        let mut message = e.to_string();
        let mut source = e.source();
        while let Some(s) = source {
            let text = s.to_string();
            if !message.contains(&text) {
                message = format!("{message}: {text}");
            }
            source = s.source();
        }
        Error { os, message }
    }
}

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        match e.os {
            None => PyValueError::new_err(e.message),
            Some(io::ErrorKind::NotFound) => PyFileNotFoundError::new_err(e.message),
            Some(io::ErrorKind::PermissionDenied) => PyPermissionError::new_err(e.message),
            Some(_) => PyOSError::new_err(e.message),
        }
    }
}

/// The operating system's error kind when `e` is a file that could not be read or written.
fn data_os(e: &vpr_data::DataError) -> Option<io::ErrorKind> {
    match e {
        vpr_data::DataError::Io { error, .. } => Some(error.kind()),
        _ => None,
    }
}

/// [`data_os`] of the project crate's errors.
fn project_os(e: &vpr_project::ProjectError) -> Option<io::ErrorKind> {
    match e {
        vpr_project::ProjectError::Data(d) => data_os(d),
        _ => None,
    }
}

/// [`data_os`] of the online path's errors.
fn localize_os(e: &vpr_localize::LocalizeError) -> Option<io::ErrorKind> {
    match e {
        vpr_localize::LocalizeError::Data(d) => data_os(d),
        _ => None,
    }
}

/// [`data_os`] of an index's errors.
fn index_os(e: &vpr_index::IndexError) -> Option<io::ErrorKind> {
    match e {
        vpr_index::IndexError::Data(d) => data_os(d),
        _ => None,
    }
}

/// [`data_os`] of the pipeline's errors, wherever in them a file failed.
fn pipeline_os(e: &vpr_pipeline::PipelineError) -> Option<io::ErrorKind> {
    use vpr_pipeline::PipelineError as P;
    match e {
        P::Data(d) => data_os(d),
        P::Project(p) => project_os(p),
        P::Localize(l) => localize_os(l),
        P::MissingFile { .. } => Some(io::ErrorKind::NotFound),
        P::Params { error, .. } | P::DatabaseNeeds { error, .. } => pipeline_os(error),
        _ => None,
    }
}

/// Each library error converts with the exception its kind calls for.
macro_rules! from_library {
    ($($ty:ty => $os:expr),* $(,)?) => {
        $(impl From<$ty> for Error {
            fn from(e: $ty) -> Self {
                let os: fn(&$ty) -> Option<io::ErrorKind> = $os;
                Error::chained(os(&e), &e)
            }
        })*
    };
}

from_library! {
    vpr_data::DataError => data_os,
    vpr_project::ProjectError => project_os,
    vpr_localize::LocalizeError => localize_os,
    vpr_index::IndexError => index_os,
    vpr_pipeline::PipelineError => pipeline_os,
    vpr_descriptors::DescriptorError => |_| None,
    vpr_classifier::ClassifierError => |_| None,
    vpr_eval::EvalError => |_| None,
    vpr_fusion::FusionError => |_| None,
    vpr_labels::LabelError => |_| None,
}
