//! Unpacking a `.tar.gz` into a new folder, all or nothing.
//!
//! [`unpack_tar_gz`] writes into a hidden staging folder beside the destination and renames it
//! into place only after the whole archive has been read and its gzip checksum verified, so a
//! truncated or corrupt archive leaves neither a destination nor a staging folder. Only
//! regular files and folders are written; an entry that could reach outside the destination
//! (an absolute path, a `..`) refuses the whole archive, as does a link or device among the
//! entries asked for.

use std::collections::BTreeSet;
use std::fs::{self, File};
use std::io::{self, BufReader, Read, Write};
use std::path::{Component, Path, PathBuf};

use flate2::read::MultiGzDecoder;
use tar::EntryType;

use crate::{ProjectError, Result};
use vpr_data::atomic::{parent_dir, sync_dir};

/// What [`unpack_tar_gz`] wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UnpackReport {
    /// Regular files written.
    pub files: usize,
    /// Their bytes in all.
    pub bytes: u64,
}

/// The prefix of staging folders (`.unpack-NAME-XXXXXX`).
const STAGING_PREFIX: &str = ".unpack-";

/// Unpacks the gzip-compressed tar `archive` into the new folder `dest`.
///
/// `keep` gets each entry's path as the archive writes it (`/`-separated, a folder's usually
/// with a trailing `/`); only regular files and folders it accepts are written, with the
/// folders above them, under `dest` at the same relative path. Pax and GNU metadata headers are
/// skipped. An entry with an absolute path or a `..` component is refused whether kept or not,
/// since it marks the archive as hostile; a kept link, device or fifo is refused too. File
/// permissions and times are not restored: files get the usual mode of new files.
///
/// `dest` must not exist yet. Everything is written into a staging folder beside `dest`
/// (files fsynced), which is renamed to `dest` only when every entry was read without error and
/// the gzip stream ended with a valid checksum; on any error the staging folder is removed.
pub fn unpack_tar_gz(
    archive: &Path,
    dest: &Path,
    keep: &dyn Fn(&str) -> bool,
) -> Result<UnpackReport> {
    let fail = |reason: String| ProjectError::Archive {
        path: archive.to_owned(),
        reason,
    };
    if dest.symlink_metadata().is_ok() {
        return Err(fail(format!(
            "cannot be unpacked into {}: it already exists",
            dest.display()
        )));
    }
    let Some(dest_name) = dest.file_name().and_then(|n| n.to_str()) else {
        return Err(fail(format!(
            "cannot be unpacked into {}: not a folder name",
            dest.display()
        )));
    };
    let parent = parent_dir(dest);
    fs::create_dir_all(parent).map_err(|e| ProjectError::io(parent, e))?;
    let file = File::open(archive).map_err(|e| ProjectError::io(archive, e))?;

    let prefix = format!("{STAGING_PREFIX}{dest_name}-");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        // A temp folder is owner-only by default; the destination gets the usual mode.
        builder.permissions(fs::Permissions::from_mode(0o777));
    }
    let staging = builder
        .tempdir_in(parent)
        .map_err(|e| ProjectError::io(parent, e))?;

    let report = unpack_into(archive, file, staging.path(), keep)?;

    fs::rename(staging.path(), dest).map_err(|e| ProjectError::io(dest, e))?;
    // The folder is at `dest` now; nothing is left for the guard to remove.
    let _ = staging.keep();
    sync_dir(parent);
    Ok(report)
}

/// Reads every entry of `file` (the archive at `archive`) and writes the kept ones under
/// `root`.
fn unpack_into(
    archive: &Path,
    file: File,
    root: &Path,
    keep: &dyn Fn(&str) -> bool,
) -> Result<UnpackReport> {
    let corrupt = |e: io::Error| ProjectError::Archive {
        path: archive.to_owned(),
        reason: format!("is truncated or corrupt: {e}"),
    };
    let refuse = |name: &str, why: &str| ProjectError::Archive {
        path: archive.to_owned(),
        reason: format!("holds entry `{name}`, which {why}; refused"),
    };
    let mut tar = tar::Archive::new(MultiGzDecoder::new(BufReader::new(file)));
    let mut report = UnpackReport::default();
    let mut folders = BTreeSet::from([root.to_owned()]);
    let mut buf = vec![0; 64 * 1024];
    for entry in tar.entries().map_err(corrupt)? {
        let mut entry = entry.map_err(corrupt)?;
        let kind = entry.header().entry_type();
        if matches!(
            kind,
            EntryType::XGlobalHeader
                | EntryType::XHeader
                | EntryType::GNULongName
                | EntryType::GNULongLink
        ) {
            continue;
        }
        let raw_name = entry.path_bytes().into_owned();
        let name = String::from_utf8_lossy(&raw_name);
        let Some(rel) = relative_path(&name) else {
            return Err(refuse(&name, "would be written outside the destination"));
        };
        if !keep(&name) {
            continue;
        }
        if std::str::from_utf8(&raw_name).is_err() {
            return Err(refuse(&name, "has a name that is not utf-8"));
        }
        let target = root.join(&rel);
        match kind {
            EntryType::Directory => {
                fs::create_dir_all(&target).map_err(|e| ProjectError::io(&target, e))?;
                folders.insert(target);
            }
            EntryType::Regular | EntryType::Continuous | EntryType::GNUSparse => {
                if rel.as_os_str().is_empty() {
                    return Err(refuse(&name, "is a file without a name"));
                }
                let dir = parent_dir(&target).to_owned();
                fs::create_dir_all(&dir).map_err(|e| ProjectError::io(&dir, e))?;
                folders.insert(dir);
                let expected = entry.size();
                let mut out = File::create(&target).map_err(|e| ProjectError::io(&target, e))?;
                let mut written = 0u64;
                loop {
                    let n = match entry.read(&mut buf) {
                        Ok(0) => break,
                        Ok(n) => n,
                        Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                        Err(e) => return Err(corrupt(e)),
                    };
                    out.write_all(&buf[..n])
                        .map_err(|e| ProjectError::io(&target, e))?;
                    written += n as u64;
                }
                // An entry's reader stops quietly at the end of the stream, so a cut inside a
                // file shows only as fewer bytes than its header announced.
                if written != expected {
                    return Err(corrupt(io::Error::new(
                        io::ErrorKind::UnexpectedEof,
                        format!("entry `{name}` ends after {written} of {expected} bytes"),
                    )));
                }
                out.sync_all().map_err(|e| ProjectError::io(&target, e))?;
                report.files += 1;
                report.bytes += written;
            }
            EntryType::Symlink | EntryType::Link => {
                return Err(refuse(&name, "is a link"));
            }
            EntryType::Char | EntryType::Block | EntryType::Fifo => {
                return Err(refuse(&name, "is a device or fifo"));
            }
            other => {
                return Err(refuse(
                    &name,
                    &format!("has unsupported type `{}`", other.as_byte().escape_ascii()),
                ));
            }
        }
    }
    // The tar reader stops at the end-of-archive blocks; reading the gzip stream to its end
    // checks its length and CRC, so an archive cut after the last entry is caught too.
    io::copy(&mut tar.into_inner(), &mut io::sink()).map_err(corrupt)?;
    for folder in &folders {
        sync_dir(folder);
    }
    Ok(report)
}

/// The path an archive entry names, relative to the destination; `None` when it is absolute or
/// climbs with `..` (or names a Windows drive), so it could land outside the destination.
fn relative_path(name: &str) -> Option<PathBuf> {
    if name.starts_with('/') {
        return None;
    }
    let mut rel = PathBuf::new();
    for part in name.split('/') {
        match part {
            "" | "." => {}
            ".." => return None,
            part => {
                let mut components = Path::new(part).components();
                match (components.next(), components.next()) {
                    (Some(Component::Normal(c)), None) => rel.push(c),
                    _ => return None,
                }
            }
        }
    }
    Some(rel)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entry_paths_stay_inside() {
        assert_eq!(relative_path("a/b/c.png"), Some(PathBuf::from("a/b/c.png")));
        assert_eq!(relative_path("./a//b/"), Some(PathBuf::from("a/b")));
        assert_eq!(relative_path("a/../../b"), None);
        assert_eq!(relative_path("/etc/passwd"), None);
        assert_eq!(relative_path(".."), None);
    }
}
