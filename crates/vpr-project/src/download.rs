//! Downloading one file over HTTP(S), with retries that resume where the last attempt stopped.
//!
//! [`download`] writes into a locked temp file beside the destination (the hidden
//! `.tmp-*.part` of [`vpr_data::atomic`], so a killed run's leftovers are cleaned up by the next
//! write into the folder) and renames it into place only when the whole body has arrived, so the
//! destination folder holds complete downloads only. [`fetch_file`] does the same for a file
//! that comes either from a base URL or from a local folder.
//!
//! A stalled server is bounded by ureq's per-read timeout (`timeout_per_read`, ureq 3.5 and
//! later): every read of the socket, for the response head and for each piece of the body,
//! waits at most [`DownloadOptions::stall_timeout`]. ureq's `timeout_recv_body` would not do:
//! it bounds the whole body, so a large file on a slow but live link would fail.

use std::cell::Cell;
use std::fs::{self, File};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Component, Path, PathBuf};
use std::thread;
use std::time::Duration;

use crate::{ProjectError, Result};
use vpr_data::atomic::{
    locked_temp_file, parent_dir, remove_stale_temp_files, sync_dir, write_atomic,
};

/// How long a download may wait, and how often it tries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DownloadOptions {
    /// The longest wait for resolving the host and for connecting to it.
    pub connect_timeout: Duration,
    /// The longest wait for the next bytes from the server, for the response head and within the
    /// body; a server that sends nothing for this long counts as stalled.
    pub stall_timeout: Duration,
    /// How many times to try in all (at least one is made).
    pub attempts: u32,
}

impl Default for DownloadOptions {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(30),
            stall_timeout: Duration::from_secs(60),
            attempts: 3,
        }
    }
}

/// How far a download has come.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// Bytes of the file received so far (back to zero when a server restarts the file).
    pub done: u64,
    /// The file's length, when the server said it.
    pub total: Option<u64>,
}

/// The wait before retry `n` (counted from 1) is `n` times this.
const BACKOFF: Duration = Duration::from_millis(500);

/// The size of the pieces a body is read and written in.
const CHUNK: usize = 64 * 1024;

/// Downloads `url` to `dest`; returns the number of bytes written.
///
/// The body goes to a temp file beside `dest`, and `progress` hears of every piece as it
/// arrives. When the server states a length (`Content-Length`, or the total of a
/// `Content-Range`), a body that ends short of it is an error, not a success. Network errors,
/// stalls, bodies that end early and 5xx answers are retried, up to `options.attempts` tries
/// in all, after a short wait that grows with each try; a retry asks for the rest of the file
/// (`Range: bytes=N-`) and continues the temp file when the server answers 206, or starts
/// over when it answers 200. Any other answer (4xx, say) fails at once. On success the file is
/// fsynced and renamed to `dest`; on failure the temp file is removed.
pub fn download(
    url: &str,
    dest: &Path,
    options: &DownloadOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<u64> {
    if !is_http_url(url) {
        return Err(download_error(url, "not an http:// or https:// url".into()));
    }
    let dir = parent_dir(dest);
    fs::create_dir_all(dir).map_err(|e| ProjectError::io(dir, e))?;
    let tmp = locked_temp_file(dir)?;
    let agent = agent(options);
    let mut part = Partial {
        file: tmp.as_file(),
        path: tmp.path(),
        done: 0,
        total: None,
    };
    let attempts = options.attempts.max(1);
    let mut attempt = 1;
    loop {
        match try_once(&agent, url, options, &mut part, progress) {
            Ok(()) => break,
            Err(Failure::Fatal(e)) => return Err(e),
            Err(Failure::Retry { reason, show_bytes }) => {
                if attempt >= attempts {
                    let bytes = if show_bytes && (part.done > 0 || part.total.is_some()) {
                        format!(", {}", part.bytes_so_far())
                    } else {
                        String::new()
                    };
                    let tries = if attempts == 1 { "attempt" } else { "attempts" };
                    return Err(download_error(
                        url,
                        format!("{reason} (after {attempts} {tries}{bytes})"),
                    ));
                }
                tracing::warn!(url, attempt, "download attempt failed, retrying: {reason}");
                thread::sleep(BACKOFF * attempt);
                attempt += 1;
            }
        }
    }
    let done = part.done;
    tmp.as_file()
        .sync_all()
        .map_err(|e| ProjectError::io(tmp.path(), e))?;
    tmp.persist(dest)
        .map_err(|e| ProjectError::io(dest, e.error))?;
    sync_dir(dir);
    remove_stale_temp_files(dir);
    Ok(done)
}

/// Fetches the file `name` from `location` into `dest_dir/name`; returns the path written.
///
/// `location` is a base URL (`http://` or `https://`, with or without a trailing `/`), from
/// which `location/name` is downloaded with [`download`], or a local folder, from which the
/// file is copied atomically (a missing file is an error naming its path). An existing file at
/// the destination is replaced: whether a file already fetched can be kept is the caller's
/// decision.
pub fn fetch_file(
    location: &str,
    name: &str,
    dest_dir: &Path,
    options: &DownloadOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<PathBuf> {
    let dest = dest_dir.join(name);
    if is_http_url(location) {
        let url = format!("{}/{name}", location.trim_end_matches('/'));
        if !is_plain_name(name) {
            return Err(download_error(
                &url,
                format!("`{name}` is not a plain file name"),
            ));
        }
        download(&url, &dest, options, progress)?;
        return Ok(dest);
    }
    if location.contains("://") {
        return Err(download_error(
            location,
            "only http:// and https:// urls or local folders are supported".into(),
        ));
    }
    let folder = Path::new(location);
    let source = folder.join(name);
    if !is_plain_name(name) {
        return Err(ProjectError::io(
            &source,
            io::Error::new(io::ErrorKind::InvalidInput, "not a plain file name"),
        ));
    }
    let meta = fs::metadata(folder).map_err(|e| ProjectError::io(folder, e))?;
    if !meta.is_dir() {
        return Err(ProjectError::io(
            folder,
            io::Error::new(
                io::ErrorKind::NotADirectory,
                "not a folder nor an http(s) url",
            ),
        ));
    }
    copy_file(&source, &dest, progress)?;
    Ok(dest)
}

/// Copies `source` to `dest` atomically, telling `progress` how far it has come.
fn copy_file(source: &Path, dest: &Path, progress: &(dyn Fn(Progress) + Sync)) -> Result<u64> {
    let mut input = File::open(source).map_err(|e| ProjectError::io(source, e))?;
    let total = input
        .metadata()
        .map_err(|e| ProjectError::io(source, e))?
        .len();
    // A read error belongs to the source, but `write_atomic` names the destination in whatever
    // its closure returns; the error is kept aside to be reported with the right path.
    let read_error = Cell::new(None);
    let mut done = 0;
    let written = write_atomic(dest, |out| {
        let mut buf = vec![0; CHUNK];
        progress(Progress {
            done: 0,
            total: Some(total),
        });
        loop {
            let n = match input.read(&mut buf) {
                Ok(0) => return Ok(()),
                Ok(n) => n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    read_error.set(Some(e));
                    return Err(io::Error::other("reading the source failed"));
                }
            };
            out.write_all(&buf[..n])?;
            done += n as u64;
            progress(Progress {
                done,
                total: Some(total),
            });
        }
    });
    if let Some(e) = read_error.take() {
        return Err(ProjectError::io(source, e));
    }
    Ok(written.map(|()| done)?)
}

/// The temp file a download is written to, and how much of the file it holds.
struct Partial<'a> {
    file: &'a File,
    path: &'a Path,
    /// Bytes in the file, all from the start of the body.
    done: u64,
    /// The whole file's length, when a server said it.
    total: Option<u64>,
}

impl Partial<'_> {
    /// Empties the file, for a server that sends the file from its start again.
    fn restart(&mut self) -> Result<(), Failure> {
        self.file
            .set_len(0)
            .and_then(|()| {
                let mut file = self.file;
                file.seek(SeekFrom::Start(0)).map(drop)
            })
            .map_err(|e| Failure::Fatal(ProjectError::io(self.path, e)))?;
        self.done = 0;
        Ok(())
    }

    fn bytes_so_far(&self) -> String {
        match self.total {
            Some(total) => format!("{} of {total} bytes", self.done),
            None => format!("{} bytes", self.done),
        }
    }

    fn progress(&self) -> Progress {
        Progress {
            done: self.done,
            total: self.total,
        }
    }
}

/// Why one attempt did not complete the download.
enum Failure {
    /// Not worth retrying: the server refused, or the local file cannot be written.
    Fatal(ProjectError),
    /// Possibly transient; `show_bytes` when the bytes received so far belong in the final
    /// message (the reason does not already say them).
    Retry { reason: String, show_bytes: bool },
}

impl Failure {
    fn retry(reason: String) -> Self {
        Self::Retry {
            reason,
            show_bytes: true,
        }
    }
}

/// One request: asks for the rest of the file (all of it when `part` is empty) and appends
/// what arrives to `part`.
fn try_once(
    agent: &ureq::Agent,
    url: &str,
    options: &DownloadOptions,
    part: &mut Partial<'_>,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<(), Failure> {
    let resume_from = part.done;
    let mut request = agent.get(url);
    if resume_from > 0 {
        request = request.header("Range", format!("bytes={resume_from}-"));
    }
    let response = request
        .call()
        .map_err(|e| request_failure(url, e, options))?;
    let status = response.status().as_u16();
    match status {
        200 => {
            if part.done > 0 {
                tracing::info!(url, "server ignored the range asked for; starting over");
                part.restart()?;
            }
            part.total = response.body().content_length();
        }
        206 => match content_range(response.headers()) {
            Some((start, total)) if start == resume_from => {
                part.total = total.or(part.total);
            }
            _ => {
                part.restart()?;
                return Err(Failure::retry(format!(
                    "server resumed elsewhere than at byte {resume_from}"
                )));
            }
        },
        416 if resume_from > 0 => {
            part.restart()?;
            return Err(Failure::retry(format!(
                "server refused to resume at byte {resume_from}"
            )));
        }
        500..=599 => {
            return Err(Failure::retry(format!(
                "server answered {}",
                status_text(status)
            )));
        }
        _ => {
            return Err(Failure::Fatal(download_error(
                url,
                format!("server answered {}", status_text(status)),
            )));
        }
    }
    progress(part.progress());
    let mut body = response.into_body().into_reader();
    let mut buf = vec![0; CHUNK];
    loop {
        let n = match body.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(body_failure(e, options, part)),
        };
        let mut file = part.file;
        file.write_all(&buf[..n])
            .map_err(|e| Failure::Fatal(ProjectError::io(part.path, e)))?;
        part.done += n as u64;
        progress(part.progress());
    }
    match part.total {
        Some(total) if part.done < total => Err(ended_early(part)),
        Some(total) if part.done > total => {
            let reason = format!("body is longer than the {total} bytes announced");
            part.restart()?;
            Err(Failure::retry(reason))
        }
        _ => Ok(()),
    }
}

/// The agent of one download: statuses come back as responses (a 404 is not retried, a 503
/// is), and bodies arrive as the server sends them.
fn agent(options: &DownloadOptions) -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_resolve(Some(options.connect_timeout))
        .timeout_connect(Some(options.connect_timeout))
        .timeout_per_read(Some(options.stall_timeout))
        .timeout_per_write(Some(options.stall_timeout))
        // Ranges and lengths then count the file's own bytes, not a re-encoding of them.
        .accept_encoding("identity")
        .build()
        .into()
}

/// What a failed request (no response head) means for the download.
fn request_failure(url: &str, e: ureq::Error, options: &DownloadOptions) -> Failure {
    use ureq::Error as E;
    match e {
        E::Timeout(ureq::Timeout::PerRead) => stalled(options),
        E::Timeout(ureq::Timeout::Resolve | ureq::Timeout::Connect) => Failure::retry(format!(
            "no connection within {}",
            seconds(options.connect_timeout)
        )),
        E::BadUri(_)
        | E::Http(_)
        | E::RequireHttpsOnly(_)
        | E::TooManyRedirects
        | E::RedirectFailed
        | E::InvalidProxyUrl
        | E::Tls(_)
        | E::TlsRequired
        | E::Pem(_)
        | E::Rustls(_) => Failure::Fatal(download_error(url, e.to_string())),
        E::Io(e) => Failure::retry(e.to_string()),
        other => Failure::retry(other.to_string()),
    }
}

/// What an error while reading the body means for the download.
fn body_failure(e: io::Error, options: &DownloadOptions, part: &Partial<'_>) -> Failure {
    match ureq::Error::from(e) {
        ureq::Error::Timeout(ureq::Timeout::PerRead) => stalled(options),
        ureq::Error::Io(e) if e.kind() == io::ErrorKind::UnexpectedEof => ended_early(part),
        ureq::Error::Io(e) => Failure::retry(e.to_string()),
        other => Failure::retry(other.to_string()),
    }
}

fn stalled(options: &DownloadOptions) -> Failure {
    Failure::retry(format!(
        "stalled, no data for {}",
        seconds(options.stall_timeout)
    ))
}

fn ended_early(part: &Partial<'_>) -> Failure {
    Failure::Retry {
        reason: format!("body ended after {}", part.bytes_so_far()),
        show_bytes: false,
    }
}

/// The first byte and the total length of a `Content-Range: bytes FIRST-LAST/TOTAL` header
/// (`TOTAL` may be `*`, unknown).
fn content_range(headers: &ureq::http::HeaderMap) -> Option<(u64, Option<u64>)> {
    let value = headers.get("content-range")?.to_str().ok()?;
    let (unit, rest) = value.trim().split_once(' ')?;
    if !unit.eq_ignore_ascii_case("bytes") {
        return None;
    }
    let (range, total) = rest.trim().split_once('/')?;
    let (first, _last) = range.split_once('-')?;
    let first = first.trim().parse().ok()?;
    let total = match total.trim() {
        "*" => None,
        t => Some(t.parse().ok()?),
    };
    Some((first, total))
}

/// `404 not found`: the code and its standard reason, lower-case like every message here.
fn status_text(status: u16) -> String {
    match ureq::http::StatusCode::from_u16(status)
        .ok()
        .and_then(|s| s.canonical_reason())
    {
        Some(reason) => format!("{status} {}", reason.to_lowercase()),
        None => status.to_string(),
    }
}

/// `2 s`, `1.5 s` or `300 ms`.
fn seconds(d: Duration) -> String {
    if d.subsec_millis() == 0 && d.as_secs() > 0 {
        format!("{} s", d.as_secs())
    } else if d.as_secs() > 0 {
        format!("{:.1} s", d.as_secs_f64())
    } else {
        format!("{} ms", d.as_millis())
    }
}

fn is_http_url(s: &str) -> bool {
    let lower = s.get(..8).unwrap_or(s).to_ascii_lowercase();
    lower.starts_with("http://") || lower.starts_with("https://")
}

/// Whether `name` is one file name, not a path that would leave the destination folder.
fn is_plain_name(name: &str) -> bool {
    let mut components = Path::new(name).components();
    matches!(components.next(), Some(Component::Normal(_))) && components.next().is_none()
}

fn download_error(url: &str, reason: String) -> ProjectError {
    ProjectError::Download {
        url: url.to_owned(),
        reason,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn content_range_is_parsed() {
        let mut headers = ureq::http::HeaderMap::new();
        headers.insert("content-range", "bytes 100-199/1000".parse().unwrap());
        assert_eq!(content_range(&headers), Some((100, Some(1000))));
        headers.insert("content-range", "bytes 5-9/*".parse().unwrap());
        assert_eq!(content_range(&headers), Some((5, None)));
        headers.insert("content-range", "items 5-9/10".parse().unwrap());
        assert_eq!(content_range(&headers), None);
    }

    #[test]
    fn statuses_and_durations_read_well() {
        assert_eq!(status_text(404), "404 not found");
        assert_eq!(status_text(599), "599");
        assert_eq!(seconds(Duration::from_secs(2)), "2 s");
        assert_eq!(seconds(Duration::from_millis(1500)), "1.5 s");
        assert_eq!(seconds(Duration::from_millis(300)), "300 ms");
    }

    #[test]
    fn names_must_be_plain() {
        assert!(is_plain_name("a.tar.gz"));
        assert!(!is_plain_name("../a.tar.gz"));
        assert!(!is_plain_name("sub/a.tar.gz"));
        assert!(!is_plain_name("/a"));
        assert!(!is_plain_name(""));
    }
}
