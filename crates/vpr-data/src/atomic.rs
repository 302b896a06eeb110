//! Crash-safe file writes: a temp file in the target's folder, fsync, then rename into place.
//!
//! A writer holds an exclusive lock on its temp file (`.tmp-*.part`) from creation to rename.
//! A process killed mid-write leaves its temp file behind unlocked; the next write into the same
//! folder removes every temp file nobody holds a lock on, so a killed run leaves no debris once
//! it is rerun, and a concurrent writer's temp file is never touched.

use std::fs;
use std::io::{self, BufWriter, Write};
use std::path::Path;

use crate::{DataError, Result};

/// The prefix of temp files (`.tmp-XXXXXX.part`).
pub const TEMP_PREFIX: &str = ".tmp-";
/// The suffix of temp files.
pub const TEMP_SUFFIX: &str = ".part";

/// Whether a file name is one of [`write_atomic`]'s temp files.
pub fn is_temp_name(name: &str) -> bool {
    name.starts_with(TEMP_PREFIX) && name.ends_with(TEMP_SUFFIX)
}

/// The path of a file that accompanies `path` (its record, say): `path` with `suffix`
/// appended to its name, which never names `path` itself.
pub fn beside(path: &Path, suffix: &str) -> std::path::PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(suffix);
    std::path::PathBuf::from(name)
}

/// Writes `path` atomically: readers see either the old file or the whole new one, never a part.
///
/// The content goes to a temp file beside `path`, is flushed and fsynced, and is renamed over
/// `path`; if `write` fails, the temp file is removed and `path` is untouched. The file gets the
/// usual permissions (0666 modulo the umask, so 0644 under the common umask 022), not the
/// owner-only 0600 of a temp file. Temp files that killed processes left in the folder are
/// removed afterwards.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<()> {
    let target = write_target(path)?;
    let path = target.as_path();
    let dir = parent_dir(path);
    fs::create_dir_all(dir).map_err(|e| folder_error(dir, e))?;
    let tmp = locked_temp_file(dir)?;
    {
        let mut out = BufWriter::new(tmp.as_file());
        write(&mut out).map_err(|e| DataError::io(path, e))?;
        out.flush().map_err(|e| DataError::io(path, e))?;
    }
    tmp.as_file()
        .sync_all()
        .map_err(|e| DataError::io(path, e))?;
    tmp.persist(path)
        .map_err(|e| DataError::io(path, e.error))?;
    sync_dir(dir);
    remove_stale_temp_files(dir);
    Ok(())
}

/// The most symbolic links [`write_target`] follows (as the kernel's `ELOOP` limit).
const MAX_LINKS: usize = 40;

/// Where a write to `path` lands, so that the rename never replaces what the caller does not
/// own: a symbolic link is followed to its final target (the link stays, the file it points to
/// is replaced, as a plain `open` for writing would do), and an existing target that is not a
/// regular file — a device such as `/dev/null`, a FIFO, a socket, a folder — is refused.
pub fn write_target(path: &Path) -> Result<std::path::PathBuf> {
    let mut target = path.to_owned();
    for _ in 0..MAX_LINKS {
        let meta = match fs::symlink_metadata(&target) {
            Ok(meta) => meta,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(target),
            Err(e) => return Err(DataError::io(&target, e)),
        };
        let kind = meta.file_type();
        if kind.is_file() {
            return Ok(target);
        }
        if !kind.is_symlink() {
            return Err(DataError::NotRegularFile {
                path: path.to_owned(),
                kind: file_kind(&kind),
            });
        }
        let link = fs::read_link(&target).map_err(|e| DataError::io(&target, e))?;
        target = parent_dir(&target).join(link);
    }
    Err(DataError::io(
        path,
        io::Error::other(format!("more than {MAX_LINKS} symbolic links to follow")),
    ))
}

/// What a file that is not a regular file is, for messages.
fn file_kind(kind: &fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if kind.is_char_device() {
            return "a character device";
        }
        if kind.is_block_device() {
            return "a block device";
        }
        if kind.is_fifo() {
            return "a fifo";
        }
        if kind.is_socket() {
            return "a socket";
        }
    }
    if kind.is_dir() {
        "a folder"
    } else {
        "not a regular file"
    }
}

/// A folder that cannot be written is reported as such, naming it.
fn folder_error(dir: &Path, e: io::Error) -> DataError {
    match e.kind() {
        io::ErrorKind::PermissionDenied | io::ErrorKind::ReadOnlyFilesystem => {
            DataError::ReadOnly {
                path: dir.to_owned(),
                reason: e.to_string(),
            }
        }
        _ => DataError::io(dir, e),
    }
}

/// A new temp file in `dir`, exclusively locked, still at its path.
///
/// Between creating the file and locking it, a cleaner in another process may lock and remove
/// it (it looked abandoned); the file is then checked to still be the one at its path, and made
/// again if not.
pub fn locked_temp_file(dir: &Path) -> Result<tempfile::NamedTempFile> {
    let mut builder = tempfile::Builder::new();
    builder.prefix(TEMP_PREFIX).suffix(TEMP_SUFFIX);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(fs::Permissions::from_mode(0o666));
    }
    let mut last = None;
    for _ in 0..8 {
        let tmp = builder.tempfile_in(dir).map_err(|e| folder_error(dir, e))?;
        tmp.as_file()
            .lock()
            .map_err(|e| DataError::io(tmp.path(), e))?;
        if still_at_its_path(&tmp) {
            return Ok(tmp);
        }
        last = Some(tmp.path().to_owned());
    }
    Err(DataError::io(
        last.unwrap_or_else(|| dir.to_owned()),
        io::Error::other("temp files keep disappearing"),
    ))
}

#[cfg(unix)]
fn still_at_its_path(tmp: &tempfile::NamedTempFile) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (fs::metadata(tmp.path()), tmp.as_file().metadata()) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn still_at_its_path(tmp: &tempfile::NamedTempFile) -> bool {
    tmp.path().exists()
}

/// Removes the temp files in `dir` that no process holds a lock on (left by a killed writer);
/// best effort.
pub fn remove_stale_temp_files(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        if !name.to_str().is_some_and(is_temp_name) {
            continue;
        }
        // Only regular files: opening a FIFO of that name would block.
        if !entry.file_type().is_ok_and(|t| t.is_file()) {
            continue;
        }
        let path = entry.path();
        if let Ok(f) = fs::File::open(&path)
            && f.try_lock().is_ok()
        {
            let _ = fs::remove_file(&path);
        }
    }
}

/// The folder a file lives in (`.` for a bare file name).
pub fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Fsyncs a folder so that a rename inside it survives a power cut; best effort, since not every
/// file system allows opening a folder.
pub fn sync_dir(dir: &Path) {
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// A name kept to safe path characters (ASCII letters, digits, `-`, `_`, `.`; anything else
/// becomes `_`, and a name of only dots becomes `_`), so it cannot climb out of a folder.
pub fn sanitize(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() || s.chars().all(|c| c == '.') {
        "_".into()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(unix)]
    #[test]
    fn writes_through_links_and_refuses_what_is_no_regular_file() {
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real.npy");
        fs::write(&real, b"old").unwrap();
        let link = dir.path().join("link.npy");
        std::os::unix::fs::symlink("real.npy", &link).unwrap();
        write_atomic(&link, |w| w.write_all(b"new")).unwrap();
        assert!(
            fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert_eq!(fs::read(&real).unwrap(), b"new");

        // A FIFO (as a device like /dev/null) is neither replaced nor written into.
        let fifo = dir.path().join("fifo");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(made.success());
        let msg = write_atomic(&fifo, |w| w.write_all(b"x"))
            .unwrap_err()
            .to_string();
        assert_eq!(
            msg,
            format!(
                "{}: is a fifo, not a regular file: refusing to replace it",
                fifo.display()
            )
        );
        use std::os::unix::fs::FileTypeExt;
        assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
        // Through a link too, and a folder likewise.
        let to_fifo = dir.path().join("to-fifo");
        std::os::unix::fs::symlink(&fifo, &to_fifo).unwrap();
        assert!(write_atomic(&to_fifo, |w| w.write_all(b"x")).is_err());
        let folder = dir.path().join("folder");
        fs::create_dir(&folder).unwrap();
        let msg = write_atomic(&folder, |w| w.write_all(b"x"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.ends_with("is a folder, not a regular file: refusing to replace it"),
            "{msg}"
        );
        assert!(folder.is_dir());
        // /dev/null itself, as root would otherwise replace it.
        assert!(write_target(Path::new("/dev/null")).is_err());
    }

    #[test]
    fn failed_write_leaves_old_content_and_no_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.txt");
        write_atomic(&path, |w| w.write_all(b"old")).unwrap();
        let err = write_atomic(&path, |w| {
            w.write_all(b"new but")?;
            Err(io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(err.to_string().contains("disk full"), "{err}");
        assert_eq!(fs::read(&path).unwrap(), b"old");
        let names: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.txt")]);
    }

    #[cfg(unix)]
    #[test]
    fn files_get_the_usual_permissions_not_0600() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.txt");
        write_atomic(&path, |w| w.write_all(b"x")).unwrap();
        let mode = fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        // Whatever the umask takes away, the file is created from 0666, not 0600.
        let probe = dir.path().join("probe");
        fs::write(&probe, b"").unwrap();
        let plain = fs::metadata(&probe).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, plain, "{mode:o} vs {plain:o}");
        assert_eq!(mode & 0o600, 0o600);
    }

    #[test]
    fn abandoned_temp_files_are_removed_and_held_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        let abandoned = dir.path().join(".tmp-abc123.part");
        fs::write(&abandoned, b"half").unwrap();
        let held = dir.path().join(".tmp-held01.part");
        fs::write(&held, b"busy").unwrap();
        let holder = fs::File::open(&held).unwrap();
        holder.lock().unwrap();
        write_atomic(&dir.path().join("a.txt"), |w| w.write_all(b"x")).unwrap();
        assert!(!abandoned.exists());
        assert!(held.exists(), "a temp file another writer holds is kept");
        drop(holder);
        write_atomic(&dir.path().join("b.txt"), |w| w.write_all(b"y")).unwrap();
        assert!(!held.exists());
    }
}
