//! Helpers for the end-to-end tests: running the real `vpr` binary and finding the shared data.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `vpr` binary built for this test run: `$VPR_BIN`, else beside the test executable in
/// cargo's target folder (`cargo test --workspace` builds it for `vpr-cli`'s own tests).
pub fn vpr_bin() -> PathBuf {
    if let Some(bin) = std::env::var_os("VPR_BIN") {
        return PathBuf::from(bin);
    }
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/test-hash → target/<profile>/vpr
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    let bin = profile_dir.join("vpr");
    assert!(
        bin.is_file(),
        "{} not found: build it first (cargo build -p vpr-cli) or set VPR_BIN",
        bin.display()
    );
    bin
}

/// The shared fixtures folder: `$VPR_SHARED`, else `../shared` beside the workspace; `None`
/// (after saying so) outside CI when it is missing, a panic under CI.
pub fn shared_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("VPR_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"));
    if dir.join("datasets").is_dir() {
        return Some(dir);
    }
    let msg = format!(
        "shared fixtures not found at {} (set VPR_SHARED)",
        dir.display()
    );
    assert!(std::env::var_os("CI").is_none(), "{msg}");
    eprintln!("not run: {msg}");
    None
}

/// `vpr` with `args` in `cwd`, with the project's manifests and no data-root override from the
/// environment, ready to be given more and run.
pub fn vpr_command<S: AsRef<std::ffi::OsStr>>(args: &[S], cwd: &Path) -> Command {
    let mut command = Command::new(vpr_bin());
    command
        .args(args)
        .current_dir(cwd)
        .env(
            "VPR_MANIFESTS",
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests"),
        )
        .env_remove("VPR_DATA_ROOT")
        .env_remove("VPR_DATA_MIRROR");
    command
}

/// Runs [`vpr_command`]; panics with its stderr unless it succeeds.
pub fn run_vpr(args: &[&str], cwd: &Path) -> Output {
    let out = vpr_command(args, cwd).output().expect("vpr runs");
    assert!(
        out.status.success(),
        "vpr {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs [`vpr_command`], which must fail (panics if it succeeds); its stderr.
pub fn fails(args: &[&str], cwd: &Path) -> String {
    let out = vpr_command(args, cwd).output().expect("vpr runs");
    assert!(!out.status.success(), "vpr {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The certified and moved counts of a shortlist fusion's summary line in `stderr`
/// (`… the top-1 of C of N queries certified exact MPF's (P %); M differ …`, as `vpr fuse` and
/// `vpr evaluate` say it); panics without one.
pub fn shortlist_counts(stderr: &str) -> (usize, usize) {
    let line = stderr
        .lines()
        .find(|l| l.contains("certified exact MPF's"))
        .unwrap_or_else(|| panic!("no shortlist summary in {stderr}"));
    let number = |text: &str| -> usize {
        let word = text.split_whitespace().next().unwrap_or_default();
        word.parse()
            .unwrap_or_else(|_| panic!("no count in {line}"))
    };
    let certified = line.split_once("the top-1 of ").map(|(_, rest)| rest);
    let moved = line.rsplit("; ").next().unwrap_or_default();
    (number(certified.unwrap_or_default()), number(moved))
}

/// How [`serve`] answers a request for a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Serving {
    /// The whole file.
    Whole,
    /// Status 404 for every file.
    NotFound,
    /// The file's first half, then nothing more for `secs` seconds (the connection held open),
    /// then the end of the connection.
    Stall {
        /// How long the server holds the connection silent.
        secs: u64,
    },
}

/// An HTTP server on 127.0.0.1 serving the files of `dir` by name, until it is dropped.
pub struct FileServer {
    /// `http://127.0.0.1:PORT/`.
    pub url: String,
    server: std::sync::Arc<tiny_http::Server>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for FileServer {
    fn drop(&mut self) {
        self.server.unblock();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A reader that gives `head`, then blocks for `secs` seconds before ending.
struct Stalling {
    head: std::io::Cursor<Vec<u8>>,
    secs: u64,
}

impl std::io::Read for Stalling {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.head.read(buf)?;
        if n == 0 && self.secs > 0 {
            std::thread::sleep(std::time::Duration::from_secs(self.secs));
            self.secs = 0;
        }
        Ok(n)
    }
}

/// Starts a [`FileServer`] for `dir` answering as `how` says (one request at a time, which is
/// all a fetch makes).
pub fn serve(dir: &Path, how: Serving) -> FileServer {
    let server =
        std::sync::Arc::new(tiny_http::Server::http("127.0.0.1:0").expect("bind 127.0.0.1"));
    let url = format!("http://{}/", server.server_addr());
    let (srv, dir) = (server.clone(), dir.to_owned());
    let thread = std::thread::spawn(move || {
        for request in srv.incoming_requests() {
            let name = request.url().trim_start_matches('/').to_owned();
            let path = dir.join(&name);
            let plain = !name.contains('/') && !name.contains("..") && path.is_file();
            let result = match (how, plain) {
                (Serving::Whole, true) => {
                    let file = std::fs::File::open(&path).expect("open served file");
                    request.respond(tiny_http::Response::from_file(file))
                }
                (Serving::Stall { secs }, true) => {
                    let bytes = std::fs::read(&path).expect("read served file");
                    let len = bytes.len();
                    let head = bytes[..len / 2].to_vec();
                    let reader = Stalling {
                        head: std::io::Cursor::new(head),
                        secs,
                    };
                    request.respond(tiny_http::Response::new(
                        tiny_http::StatusCode(200),
                        Vec::new(),
                        reader,
                        Some(len),
                        None,
                    ))
                }
                _ => request.respond(tiny_http::Response::empty(404)),
            };
            let _ = result;
        }
    });
    FileServer {
        url,
        server,
        thread: Some(thread),
    }
}
