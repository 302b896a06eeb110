//! Downloads from HTTP servers on 127.0.0.1 started inside each test: plain, refused, cut
//! short, stalled; the destination folder holds a complete file or nothing.
//!
//! Servers that must misbehave precisely (close mid-body, stall, ignore a range) are raw
//! `TcpListener`s; every test uses timeouts of a second or two, so none can hang.

use std::fs;
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use vpr_project::download::{DownloadOptions, Progress, download, fetch_file};

/// Short timeouts, so a failing test fails in seconds.
fn quick(attempts: u32) -> DownloadOptions {
    DownloadOptions {
        connect_timeout: Duration::from_secs(2),
        stall_timeout: Duration::from_secs(1),
        attempts,
    }
}

/// A body of `n` bytes that is not a repetition of a short pattern.
fn body(n: usize) -> Vec<u8> {
    (0..n)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect()
}

/// The names in a folder, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn no_progress(_: Progress) {}

/// What a raw server saw of one request.
#[derive(Debug, Clone)]
struct Seen {
    /// The first byte of a `Range: bytes=N-` header.
    range_from: Option<usize>,
}

/// A raw HTTP server: every connection is read up to the end of its request head and handed,
/// with its index (from 0), to `respond` on a thread of its own; the connection closes when
/// `respond` returns. Returns the base URL and what each request asked for.
fn raw_server(
    respond: impl Fn(usize, &Seen, &mut TcpStream) + Send + Sync + 'static,
) -> (String, Arc<Mutex<Vec<Seen>>>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let seen = Arc::new(Mutex::new(Vec::new()));
    let respond = Arc::new(respond);
    let log = Arc::clone(&seen);
    thread::spawn(move || {
        for (i, stream) in listener.incoming().enumerate() {
            let Ok(mut stream) = stream else { return };
            let respond = Arc::clone(&respond);
            let log = Arc::clone(&log);
            thread::spawn(move || {
                let request = read_request(&stream);
                log.lock().unwrap().push(request.clone());
                respond(i, &request, &mut stream);
            });
        }
    });
    (url, seen)
}

fn read_request(stream: &TcpStream) -> Seen {
    let mut reader = BufReader::new(stream);
    let mut range_from = None;
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
            break;
        }
        let lower = line.to_ascii_lowercase();
        if let Some(v) = lower.strip_prefix("range: bytes=") {
            range_from = v.trim().trim_end_matches('-').parse().ok();
        }
    }
    Seen { range_from }
}

/// Writes a response head; the connection closes after the response either way.
fn head(stream: &mut TcpStream, status: &str, headers: &[(&str, String)]) {
    let mut text = format!("HTTP/1.1 {status}\r\nConnection: close\r\n");
    for (k, v) in headers {
        text.push_str(&format!("{k}: {v}\r\n"));
    }
    text.push_str("\r\n");
    stream.write_all(text.as_bytes()).unwrap();
}

/// Answers 200 with the whole of `data`.
fn send_all(stream: &mut TcpStream, data: &[u8]) {
    head(
        stream,
        "200 OK",
        &[("Content-Length", data.len().to_string())],
    );
    let _ = stream.write_all(data);
}

/// Answers 200 announcing all of `data` but sends only its first `cut` bytes.
fn send_cut(stream: &mut TcpStream, data: &[u8], cut: usize) {
    head(
        stream,
        "200 OK",
        &[("Content-Length", data.len().to_string())],
    );
    let _ = stream.write_all(&data[..cut]);
}

/// Answers 206 with `data[from..]`.
fn send_rest(stream: &mut TcpStream, data: &[u8], from: usize) {
    let rest = &data[from..];
    head(
        stream,
        "206 Partial Content",
        &[
            ("Content-Length", rest.len().to_string()),
            (
                "Content-Range",
                format!("bytes {from}-{}/{}", data.len() - 1, data.len()),
            ),
        ],
    );
    let _ = stream.write_all(rest);
}

/// Serves `data` with tiny_http for one request; `chunked` sends it without a length.
fn tiny_server(data: Vec<u8>, chunked: bool) -> std::net::SocketAddr {
    let server = tiny_http::Server::http("127.0.0.1:0").unwrap();
    let addr = server.server_addr().to_ip().unwrap();
    thread::spawn(move || {
        for request in server.incoming_requests().take(1) {
            let threshold = if chunked { 0 } else { usize::MAX };
            let response =
                tiny_http::Response::from_data(data.clone()).with_chunked_threshold(threshold);
            let _ = request.respond(response);
        }
    });
    addr
}

#[test]
fn plain_download_reports_progress_up_to_the_total() {
    let data = body(300_000);
    let addr = tiny_server(data.clone(), false);
    let dir = tempfile::tempdir().unwrap();
    let dest = dir.path().join("x.bin");
    let seen = Mutex::new(Vec::new());
    let n = download(&format!("http://{addr}/x.bin"), &dest, &quick(1), &|p| {
        seen.lock().unwrap().push(p)
    })
    .unwrap();
    assert_eq!(n, data.len() as u64);
    assert_eq!(fs::read(&dest).unwrap(), data);
    assert_eq!(names(dir.path()), ["x.bin"]);
    let seen = seen.into_inner().unwrap();
    assert!(
        seen.len() > 2,
        "progress is reported as bytes arrive: {seen:?}"
    );
    assert!(seen.windows(2).all(|w| w[0].done <= w[1].done));
    assert!(seen.iter().all(|p| p.total == Some(data.len() as u64)));
    assert_eq!(seen.last().unwrap().done, data.len() as u64);
}

#[test]
fn chunked_download_without_a_length_completes() {
    let data = body(100_000);
    let addr = tiny_server(data.clone(), true);
    let dir = tempfile::tempdir().unwrap();
    let dest = dir.path().join("x.bin");
    let last = Mutex::new(None);
    let n = download(&format!("http://{addr}/x.bin"), &dest, &quick(1), &|p| {
        *last.lock().unwrap() = Some(p)
    })
    .unwrap();
    assert_eq!(n, data.len() as u64);
    assert_eq!(fs::read(&dest).unwrap(), data);
    assert_eq!(
        last.into_inner().unwrap(),
        Some(Progress {
            done: 100_000,
            total: None
        })
    );
}

#[test]
fn not_found_fails_at_once_naming_url_and_status() {
    let (url, seen) =
        raw_server(|_, _, stream| head(stream, "404 Not Found", &[("Content-Length", "0".into())]));
    let dir = tempfile::tempdir().unwrap();
    let url = format!("{url}/missing.tar.gz");
    let err = download(
        &url,
        &dir.path().join("missing.tar.gz"),
        &quick(3),
        &no_progress,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains(&url), "{err}");
    assert!(err.contains("404 not found"), "{err}");
    assert_eq!(seen.lock().unwrap().len(), 1, "a 4xx is not retried");
    assert!(names(dir.path()).is_empty(), "{:?}", names(dir.path()));
}

#[test]
fn body_cut_short_is_resumed_with_a_range() {
    let data = body(100_000);
    let served = data.clone();
    let (url, seen) = raw_server(move |i, request, stream| match (i, request.range_from) {
        (0, None) => send_cut(stream, &served, 40_000),
        (_, Some(from)) => send_rest(stream, &served, from),
        _ => head(stream, "400 Bad Request", &[("Content-Length", "0".into())]),
    });
    let dir = tempfile::tempdir().unwrap();
    let dest = dir.path().join("x.bin");
    let n = download(&format!("{url}/x.bin"), &dest, &quick(3), &no_progress).unwrap();
    assert_eq!(n, data.len() as u64);
    assert_eq!(fs::read(&dest).unwrap(), data);
    let ranges: Vec<_> = seen.lock().unwrap().iter().map(|s| s.range_from).collect();
    assert_eq!(ranges, [None, Some(40_000)]);
    assert_eq!(names(dir.path()), ["x.bin"]);
}

#[test]
fn server_ignoring_the_range_makes_the_download_start_over() {
    let data = body(100_000);
    let served = data.clone();
    let (url, seen) = raw_server(move |i, _, stream| {
        if i == 0 {
            send_cut(stream, &served, 40_000)
        } else {
            send_all(stream, &served)
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let dest = dir.path().join("x.bin");
    let seen_progress = Mutex::new(Vec::new());
    let n = download(&format!("{url}/x.bin"), &dest, &quick(3), &|p| {
        seen_progress.lock().unwrap().push(p.done)
    })
    .unwrap();
    assert_eq!(n, data.len() as u64);
    assert_eq!(fs::read(&dest).unwrap(), data);
    let ranges: Vec<_> = seen.lock().unwrap().iter().map(|s| s.range_from).collect();
    assert_eq!(ranges, [None, Some(40_000)], "the retry asked for the rest");
    assert_eq!(seen_progress.into_inner().unwrap().last(), Some(&100_000));
    assert_eq!(names(dir.path()), ["x.bin"]);
}

#[test]
fn server_error_is_retried() {
    let data = body(10_000);
    let served = data.clone();
    let (url, seen) = raw_server(move |i, _, stream| {
        if i == 0 {
            head(
                stream,
                "503 Service Unavailable",
                &[("Content-Length", "0".into())],
            )
        } else {
            send_all(stream, &served)
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let dest = dir.path().join("x.bin");
    download(&format!("{url}/x.bin"), &dest, &quick(2), &no_progress).unwrap();
    assert_eq!(fs::read(&dest).unwrap(), data);
    assert_eq!(seen.lock().unwrap().len(), 2);
}

#[test]
fn stalled_body_fails_within_the_stall_timeout() {
    let data = body(100_000);
    let (url, seen) = raw_server(move |_, _, stream| {
        send_cut(stream, &data, 1234);
        stream.flush().unwrap();
        // Keeps the connection open and silent, far longer than the test may take.
        thread::sleep(Duration::from_secs(120));
    });
    let dir = tempfile::tempdir().unwrap();
    let url = format!("{url}/x.bin");
    let started = Instant::now();
    let err = download(&url, &dir.path().join("x.bin"), &quick(2), &no_progress)
        .unwrap_err()
        .to_string();
    let took = started.elapsed();
    // Two stalls of 1 s and a backoff of 0.5 s.
    assert!(took < Duration::from_secs(6), "took {took:?}: {err}");
    assert!(took >= Duration::from_secs(2), "took {took:?}: {err}");
    assert!(err.contains(&url), "{err}");
    assert!(err.contains("stalled, no data for 1 s"), "{err}");
    assert!(
        err.contains("after 2 attempts, 1234 of 100000 bytes"),
        "{err}"
    );
    assert_eq!(seen.lock().unwrap().len(), 2);
    assert!(names(dir.path()).is_empty(), "{:?}", names(dir.path()));
}

#[test]
fn silent_server_counts_as_stalled() {
    let (url, _) = raw_server(|_, _, _| thread::sleep(Duration::from_secs(120)));
    let dir = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let err = download(
        &format!("{url}/x.bin"),
        &dir.path().join("x.bin"),
        &quick(1),
        &no_progress,
    )
    .unwrap_err()
    .to_string();
    assert!(started.elapsed() < Duration::from_secs(4), "{err}");
    assert!(err.contains("stalled"), "{err}");
    assert!(names(dir.path()).is_empty());
}

#[test]
fn body_always_cut_short_fails_after_every_attempt() {
    let data = body(100_000);
    let (url, seen) = raw_server(move |_, request, stream| {
        // Honours the range, but never sends more than 10 000 bytes.
        match request.range_from {
            None => send_cut(stream, &data, 10_000),
            Some(from) => {
                let rest = &data[from..];
                head(
                    stream,
                    "206 Partial Content",
                    &[
                        ("Content-Length", rest.len().to_string()),
                        (
                            "Content-Range",
                            format!("bytes {from}-{}/{}", data.len() - 1, data.len()),
                        ),
                    ],
                );
                let _ = stream.write_all(&rest[..10_000]);
            }
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let url = format!("{url}/x.bin");
    let err = download(&url, &dir.path().join("x.bin"), &quick(3), &no_progress)
        .unwrap_err()
        .to_string();
    assert!(err.contains(&url), "{err}");
    assert!(
        err.contains("body ended after 30000 of 100000 bytes (after 3 attempts)"),
        "{err}"
    );
    let ranges: Vec<_> = seen.lock().unwrap().iter().map(|s| s.range_from).collect();
    assert_eq!(ranges, [None, Some(10_000), Some(20_000)]);
    assert!(names(dir.path()).is_empty(), "{:?}", names(dir.path()));
}

#[test]
fn fetch_file_from_a_base_url() {
    let data = body(5_000);
    let served = data.clone();
    let (url, _) = raw_server(move |_, _, stream| send_all(stream, &served));
    let dir = tempfile::tempdir().unwrap();
    let path = fetch_file(
        &format!("{url}/files/"),
        "a.tar.gz",
        dir.path(),
        &quick(1),
        &no_progress,
    )
    .unwrap();
    assert_eq!(path, dir.path().join("a.tar.gz"));
    assert_eq!(fs::read(&path).unwrap(), data);
}

#[test]
fn fetch_file_from_a_folder() {
    let src = tempfile::tempdir().unwrap();
    let data = body(200_000);
    fs::write(src.path().join("a.tar.gz"), &data).unwrap();
    let dest = tempfile::tempdir().unwrap();
    let location = src.path().to_str().unwrap();
    let seen = Mutex::new(Vec::new());
    let path = fetch_file(location, "a.tar.gz", dest.path(), &quick(1), &|p| {
        seen.lock().unwrap().push(p)
    })
    .unwrap();
    assert_eq!(path, dest.path().join("a.tar.gz"));
    assert_eq!(fs::read(&path).unwrap(), data);
    assert_eq!(
        seen.into_inner().unwrap().last(),
        Some(&Progress {
            done: 200_000,
            total: Some(200_000)
        })
    );
    assert_eq!(names(dest.path()), ["a.tar.gz"]);

    let err = fetch_file(location, "b.tar.gz", dest.path(), &quick(1), &no_progress)
        .unwrap_err()
        .to_string();
    let missing = src.path().join("b.tar.gz");
    assert!(err.contains(&missing.display().to_string()), "{err}");
    assert_eq!(names(dest.path()), ["a.tar.gz"]);
}

/// GitHub answers `archive/<commit>.tar.gz` with a redirect to its code-load host: followed.
#[test]
fn redirects_are_followed() {
    let data = body(5000);
    let served = data.clone();
    let (url, seen) = raw_server(move |i, _, stream| {
        let head = if i == 0 {
            "HTTP/1.1 302 Found\r\nLocation: /real.tar.gz\r\nContent-Length: 0\r\nConnection: close\r\n\r\n".to_owned()
        } else {
            format!(
                "HTTP/1.1 200 OK\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                served.len()
            )
        };
        stream.write_all(head.as_bytes()).unwrap();
        if i > 0 {
            stream.write_all(&served).unwrap();
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let dest = dir.path().join("a.tar.gz");
    let n = download(
        &format!("{url}/archive/a.tar.gz"),
        &dest,
        &quick(1),
        &no_progress,
    )
    .unwrap();
    assert_eq!(n, 5000);
    assert_eq!(fs::read(&dest).unwrap(), data);
    assert_eq!(seen.lock().unwrap().len(), 2);
}
