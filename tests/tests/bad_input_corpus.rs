//! The bad-input corpus (`tests/corpus/`): every broken image, dataset layout, ground truth,
//! matrix, import, model, manifest, parameter, output, store and localisation database listed
//! in `cases.toml` goes through the real `vpr` binary, which must exit with status 1 (no panic,
//! no abort), print the case's exact error line naming what is wrong, stay within an address
//! space of 4 GiB and a minute, leave a pre-existing output as it was, and create nothing in
//! its working folder (which would be a sign of code run from the input).

use std::os::unix::fs::FileTypeExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde::Deserialize;

/// The address space each run gets: far above what any case needs (the binary with libtorch
/// and ONNX Runtime maps well under 1 GiB at start), far below the bombs (a 626 GB SAD
/// thumbnail, a 7.5 GB pickle expansion, a 16 GB hidden layer).
const ADDRESS_SPACE: u64 = 4 << 30;
/// How long one run may take.
const DEADLINE: Duration = Duration::from_secs(60);

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    name: String,
    what: String,
    args: Vec<String>,
    /// What the error must name: the file, or the flag for a command-line mistake.
    names: String,
    error: String,
    /// What stands at `{tmp}/out.npy` before the run and must stand unchanged after it:
    /// `file` (a few bytes), `dir` (an empty folder), `fifo`, or `copy:PATH` (a corpus file).
    #[serde(default)]
    output: Option<String>,
}

#[derive(Debug, Deserialize)]
struct Cases {
    case: Vec<Case>,
}

/// The kinds of case, each of which must have several.
const KINDS: &[&str] = &[
    "image",
    "dataset",
    "layout",
    "ground truth",
    "matrix",
    "import",
    "model",
    "manifest",
    "parameter",
    "output",
    "store",
    "localize",
];

/// What stood at the output path, to compare after the run.
#[derive(Debug, PartialEq)]
enum Before {
    Bytes(Vec<u8>),
    Folder(Vec<std::ffi::OsString>),
    Fifo,
}

fn prepare_output(out: &Path, setup: &str, corpus: &Path) -> Before {
    match setup {
        "file" => std::fs::write(out, b"pre-existing output\n").unwrap(),
        "dir" => std::fs::create_dir(out).unwrap(),
        "fifo" => {
            let made = Command::new("mkfifo").arg(out).status().unwrap();
            assert!(made.success(), "mkfifo {}", out.display());
        }
        copy => {
            let from = copy
                .strip_prefix("copy:")
                .unwrap_or_else(|| panic!("output `{copy}`"));
            std::fs::copy(corpus.join(from), out).unwrap();
        }
    }
    observe(out)
}

fn observe(out: &Path) -> Before {
    let meta = std::fs::symlink_metadata(out).unwrap();
    if meta.file_type().is_fifo() {
        Before::Fifo
    } else if meta.is_dir() {
        let mut names: Vec<_> = std::fs::read_dir(out)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        names.sort();
        Before::Folder(names)
    } else {
        Before::Bytes(std::fs::read(out).unwrap())
    }
}

/// Runs `vpr` under the address-space limit, killing it at the deadline; the exit code
/// (`None` for a signal or a kill), its stderr, and whether the deadline struck.
fn run_bounded(args: &[String], dir: &Path, manifests: &Path) -> (Option<i32>, String, bool) {
    let mut child = Command::new("prlimit")
        .arg(format!("--as={ADDRESS_SPACE}"))
        .arg("--")
        .arg(vpr_tests::vpr_bin())
        .args(args)
        .current_dir(dir)
        .env("VPR_MANIFESTS", manifests)
        .env("VPR_ARTIFACTS", dir.join("artifacts"))
        .env("RUST_BACKTRACE", "1")
        .env_remove("VPR_DATA_ROOT")
        .env_remove("VPR_DATA_MIRROR")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("prlimit (util-linux) runs each case under a memory limit");
    let stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let start = Instant::now();
    let mut timed_out = false;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > DEADLINE {
            timed_out = true;
            let _ = child.kill();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    (status.code(), reader.join().unwrap(), timed_out)
}

#[test]
fn every_corpus_case_fails_cleanly_naming_its_file() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let corpus = root.join("corpus");
    let text = std::fs::read_to_string(corpus.join("cases.toml")).unwrap();
    let cases: Cases = toml::from_str(&text).unwrap();
    for kind in KINDS {
        let n = cases.case.iter().filter(|c| c.what == *kind).count();
        assert!(n >= 2, "only {n} {kind} cases");
    }
    assert!(cases.case.len() >= 100, "{} cases", cases.case.len());
    let manifests = root.join("../data-manifests").canonicalize().unwrap();
    let mut failures = Vec::new();
    for case in &cases.case {
        assert!(
            KINDS.contains(&case.what.as_str()),
            "{}: {}",
            case.name,
            case.what
        );
        let tmp = tempfile::tempdir().unwrap();
        let fill = |s: &str| {
            s.replace("{corpus}", corpus.to_str().unwrap())
                .replace("{tmp}", tmp.path().to_str().unwrap())
                .replace("{manifests}", manifests.to_str().unwrap())
        };
        let args: Vec<String> = case.args.iter().map(|a| fill(a)).collect();
        let out = tmp.path().join("out.npy");
        let before = case
            .output
            .as_deref()
            .map(|setup| prepare_output(&out, setup, &corpus));
        let (code, stderr, timed_out) = run_bounded(&args, tmp.path(), &manifests);
        let names = fill(&case.names);
        let error = fill(&case.error);
        let mut problems = Vec::new();
        if timed_out {
            problems.push(format!("still running after {DEADLINE:?}"));
        }
        if code != Some(1) {
            problems.push(format!("exit status {code:?}"));
        }
        if stderr.contains("panicked") || stderr.contains("RUST_BACKTRACE") {
            problems.push("panic".to_owned());
        }
        if !error.contains(&names) {
            problems.push(format!("the expected error does not name {names}"));
        }
        if !stderr.lines().any(|l| l == error) {
            problems.push(format!("no line `{error}`"));
        }
        if let Some(before) = before
            && observe(&out) != before
        {
            problems.push(format!("{} changed", out.display()));
        }
        // Nothing is left behind in the working folder but the artifact store and the output
        // the case put there: no file a pickle's `os.system` would have made, no half-write.
        let left: Vec<_> = std::fs::read_dir(tmp.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .filter(|n| n != "artifacts" && !(case.output.is_some() && n == "out.npy"))
            .collect();
        if !left.is_empty() {
            problems.push(format!("left {left:?}"));
        }
        if !problems.is_empty() {
            failures.push(format!(
                "{}: {}\n  vpr {}\n  stderr: {}",
                case.name,
                problems.join("; "),
                args.join(" "),
                stderr.trim()
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.case.len(),
        failures.join("\n")
    );
}
