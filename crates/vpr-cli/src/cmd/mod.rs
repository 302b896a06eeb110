//! The subcommands, one module each.

pub mod data;
pub mod evaluate;
pub mod experiment;
pub mod fuse;
pub mod import;
pub mod index;
pub mod labels;
pub mod localize;
pub mod predict;
pub mod recall;
pub mod report;
pub mod similarity;
#[cfg(feature = "train")]
pub mod train;
