//! The subcommands, one module each.

pub mod data;
pub mod import;
pub mod recall;
