//! The bad-input corpus (`tests/corpus/`): every broken dataset, ground truth, matrix, model and
//! manifest listed in `cases.toml` goes through the real `vpr` binary, which must exit with
//! status 1, print the case's exact error line naming the file, and never panic.

use std::path::Path;
use std::process::Command;

use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    name: String,
    what: String,
    args: Vec<String>,
    file: String,
    error: String,
}

#[derive(Debug, Deserialize)]
struct Cases {
    case: Vec<Case>,
}

#[test]
fn every_corpus_case_fails_cleanly_naming_its_file() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    let text = std::fs::read_to_string(corpus.join("cases.toml")).unwrap();
    let cases: Cases = toml::from_str(&text).unwrap();
    let kinds = ["dataset", "ground truth", "matrix", "model", "manifest"];
    for kind in kinds {
        let n = cases.case.iter().filter(|c| c.what == kind).count();
        assert!(n >= 4, "only {n} {kind} cases");
    }
    assert!(cases.case.len() >= 30, "{} cases", cases.case.len());
    let manifests = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests");
    let mut failures = Vec::new();
    for case in &cases.case {
        assert!(
            kinds.contains(&case.what.as_str()),
            "{}: {}",
            case.name,
            case.what
        );
        let tmp = tempfile::tempdir().unwrap();
        let fill = |s: &str| {
            s.replace("{corpus}", corpus.to_str().unwrap())
                .replace("{tmp}", tmp.path().to_str().unwrap())
        };
        let args: Vec<String> = case.args.iter().map(|a| fill(a)).collect();
        let out = Command::new(vpr_tests::vpr_bin())
            .args(&args)
            .current_dir(tmp.path())
            .env("VPR_MANIFESTS", &manifests)
            .env("VPR_ARTIFACTS", tmp.path().join("artifacts"))
            .env("RUST_BACKTRACE", "1")
            .env_remove("VPR_DATA_ROOT")
            .env_remove("VPR_DATA_MIRROR")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        let file = fill(&case.file);
        let error = fill(&case.error);
        let mut problems = Vec::new();
        if out.status.code() != Some(1) {
            problems.push(format!("exit status {:?}", out.status.code()));
        }
        if stderr.contains("panicked") || stderr.contains("RUST_BACKTRACE") {
            problems.push("panic".to_owned());
        }
        if !error.contains(&file) {
            problems.push(format!("the expected error does not name {file}"));
        }
        if !stderr.lines().any(|l| l == error) {
            problems.push(format!("no line `{error}`"));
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
        // Nothing is left behind in the temp folder but an empty artifact store.
        let left: Vec<_> = std::fs::read_dir(tmp.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .filter(|n| n != "artifacts")
            .collect();
        assert!(left.is_empty(), "{}: left {left:?}", case.name);
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.case.len(),
        failures.join("\n")
    );
}
