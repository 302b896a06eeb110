//! The subcommands, one module each.

pub mod data;
pub mod experiment;
pub mod fuse;
pub mod import;
pub mod labels;
pub mod predict;
pub mod recall;
pub mod similarity;
#[cfg(feature = "train")]
pub mod train;
