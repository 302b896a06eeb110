//! The subcommands, one module each.

pub mod data;
pub mod describe;
pub mod evaluate;
pub mod experiment;
pub mod export;
pub mod fuse;
pub mod gt;
pub mod import;
pub mod index;
pub mod labels;
pub mod localize;
pub mod predict;
pub mod recall;
pub mod report;
pub mod sequence;
pub mod similarity;
pub mod train;
pub mod viz;

/// Refuses an output path that names one of the command's own inputs (the same file, through
/// any path or hard or symbolic link): writing it would replace what the command reads, and the input is not the
/// command's to replace. The write itself ([`vpr_data::atomic::write_atomic`]) refuses devices,
/// FIFOs and folders; this is the one check it cannot make, not knowing the inputs.
pub fn refuse_input_as_output<'a>(
    out: &std::path::Path,
    inputs: impl IntoIterator<Item = &'a std::path::Path>,
) -> anyhow::Result<()> {
    use std::os::unix::fs::MetadataExt;
    // Files are compared by device and inode, from their metadata alone: opening a FIFO to
    // compare it would block, or take a byte-stream input from the command that reads it.
    let identity = |path: &std::path::Path| {
        std::fs::metadata(path)
            .ok()
            .filter(|m| m.is_file())
            .map(|m| (m.dev(), m.ino()))
    };
    // A file that does not exist yet is nobody's input; anything but a regular file the write
    // refuses anyway.
    let Some(target) = identity(out) else {
        return Ok(());
    };
    for input in inputs {
        if identity(input) == Some(target) {
            anyhow::bail!(
                "{}: is also an input of this command ({}); refusing to replace it",
                out.display(),
                input.display()
            );
        }
    }
    Ok(())
}

/// `--allow-gaps`, for commands that open a dataset folder by path.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct GapsArg {
    /// Accept a dataset whose image numbering skips numbers, and drop ground-truth references
    /// past the last reference (by default both are errors, since a missing file would shift
    /// every later index).
    #[arg(long)]
    allow_gaps: bool,
}

impl GapsArg {
    /// The choice as the library takes it.
    pub fn gaps(self) -> vpr_data::Gaps {
        if self.allow_gaps {
            vpr_data::Gaps::Allow
        } else {
            vpr_data::Gaps::Refuse
        }
    }
}

/// Writes `value` as pretty JSON with a final newline, atomically, and says so.
pub fn write_json(
    ctx: &crate::context::Context,
    path: &std::path::Path,
    value: &impl serde::Serialize,
) -> anyhow::Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value)?;
    bytes.push(b'\n');
    vpr_data::atomic::write_atomic(path, |w| w.write_all(&bytes))?;
    ctx.say(format!("wrote {}", path.display()));
    Ok(())
}

/// Parses `key=value` overrides: the value as a TOML value, else as a string.
pub(crate) fn parse_overrides(sets: &[String]) -> anyhow::Result<toml::Table> {
    let mut table = toml::Table::new();
    for set in sets {
        let (key, value) = set
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("--set `{set}`: expected key=value"))?;
        let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_owned()));
        table.insert(key.trim().to_owned(), parsed);
    }
    Ok(table)
}

/// The similarity matrices at `paths`, each checked against `ds`'s queries and references.
pub(crate) fn read_matrices(
    ds: &vpr_data::Dataset,
    paths: &[std::path::PathBuf],
) -> anyhow::Result<Vec<ndarray::Array2<f32>>> {
    paths
        .iter()
        .map(|p| {
            let m = vpr_data::npy::read_matrix_f32(p)?;
            ds.check_matrix(p, m.nrows(), m.ncols())?;
            Ok(m)
        })
        .collect()
}
