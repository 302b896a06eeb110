//! Crash safety and concurrency of the experiment stages on real data (HOG at 64x64 and SAD on
//! 32x16 thumbnails, on corridor; cheap techniques to keep the file near 2 minutes on 2 cores): a run SIGKILLed at 20 seeded random moments and rerun to
//! completion after each ends with the same `report.json` as an uninterrupted run and a store
//! in good order; two runs at once on one store both finish with that report; a read-only
//! store fails with a message naming it.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use vpr_project::ArtifactStore;
use vpr_tests::{shared_dir, vpr_bin};

const EXPERIMENT: &str = r#"
name = "crash"
datasets = [{ name = "corridor", role = "combined" }]
base = "hog-64"
candidates = ["sad"]
[classifier]
pca_dims = 16
max_epochs = 20
seed = 3
"#;

/// Cheap techniques for this test, beside the repository's dataset manifest.
const TECHNIQUES: &str = r#"
[[technique]]
name = "sad"
kind = "sad"
description = "SAD of 32x16 thumbnails over 8x8 patches"
params = { width = 32, height = 16, patch = 8 }

[[technique]]
name = "hog-64"
kind = "hog"
description = "HOG at a working resolution of 64x64"
params = { size = 64 }
"#;

/// The stages in order, each a `vpr` command on the experiment (two seeds, to keep the rounds
/// short while a kill can still fall between two seeds' models).
const STAGES: [&[&str]; 6] = [
    &["experiment", "similarity"],
    &["labels"],
    &["train", "--seeds", "2"],
    &["predict"],
    &["evaluate", "--out", "{results}", "--seeds", "2"],
    &["report", "--results", "{results}"],
];

struct Setup {
    dir: PathBuf,
    data_root: PathBuf,
    manifests: PathBuf,
    experiment: PathBuf,
}

impl Setup {
    fn command(&self, stage: &[&str], store: &Path, results: &Path) -> Command {
        let mut cmd = Command::new(vpr_bin());
        cmd.arg("--quiet")
            .arg("--data-root")
            .arg(&self.data_root)
            .arg("--artifacts")
            .arg(store);
        for a in stage {
            cmd.arg(a.replace("{results}", results.to_str().unwrap()));
        }
        if stage[0] != "report" {
            cmd.arg("--experiment").arg(&self.experiment);
        }
        cmd.current_dir(&self.dir)
            .env("VPR_MANIFESTS", &self.manifests)
            .env_remove("VPR_DATA_ROOT")
            .env_remove("VPR_DATA_MIRROR")
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        cmd
    }

    /// Runs every stage; with `kill_after`, SIGKILLs the stage running at that moment and
    /// returns whether it did.
    fn run(&self, store: &Path, results: &Path, kill_after: Option<Duration>) -> bool {
        let start = Instant::now();
        for stage in STAGES {
            let mut child = self.command(stage, store, results).spawn().unwrap();
            loop {
                if let Some(status) = child.try_wait().unwrap() {
                    if !status.success() {
                        let mut err = String::new();
                        use std::io::Read as _;
                        child
                            .stderr
                            .take()
                            .unwrap()
                            .read_to_string(&mut err)
                            .unwrap();
                        panic!("vpr {stage:?} failed: {err}");
                    }
                    break;
                }
                if kill_after.is_some_and(|k| start.elapsed() >= k) {
                    child.kill().unwrap(); // SIGKILL
                    child.wait().unwrap();
                    return true;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        false
    }
}

fn setup(dir: &Path) -> Option<Setup> {
    let shared = shared_dir()?;
    let experiment = dir.join("crash.toml");
    fs::write(&experiment, EXPERIMENT).unwrap();
    let manifests = dir.join("manifests");
    fs::create_dir(&manifests).unwrap();
    fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests/datasets.toml"),
        manifests.join("datasets.toml"),
    )
    .unwrap();
    fs::write(manifests.join("techniques.toml"), TECHNIQUES).unwrap();
    Some(Setup {
        dir: dir.to_owned(),
        data_root: shared.join("datasets"),
        manifests,
        experiment,
    })
}

/// Temp files anywhere under `dir`.
fn temp_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = fs::read_dir(dir) else {
        return out;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(temp_files(&p));
        } else {
            let name = e.file_name().to_string_lossy().into_owned();
            if vpr_data::atomic::is_temp_name(&name) || name.ends_with(".tmp") {
                out.push(p);
            }
        }
    }
    out
}

/// A small seeded generator (splitmix64), so the kill moments are the same every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

#[test]
fn killed_twenty_times_and_rerun_gives_the_uninterrupted_report() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(s) = setup(tmp.path()) else { return };
    let clean_store = tmp.path().join("clean");
    let clean_results = tmp.path().join("clean-results");
    let start = Instant::now();
    s.run(&clean_store, &clean_results, None);
    let cold = start.elapsed();
    let expected = fs::read(clean_results.join("report.json")).unwrap();
    // A rerun with everything stored: the least any round takes, so a kill within it always
    // lands (in a cache hit or in the work the round's deletions caused).
    let start = Instant::now();
    s.run(&clean_store, &clean_results, None);
    let warm = start.elapsed();
    assert!(
        warm < cold,
        "a warm run ({warm:?}) is not faster than a cold one ({cold:?})"
    );

    let store = tmp.path().join("store");
    let results = tmp.path().join("results");
    let mut rng = Rng(20);
    let mut kills = 0;
    // Rounds go on until 20 runs were killed (a run may, rarely, finish before its moment).
    let mut i = 0;
    while kills < 20 {
        assert!(i < 30, "only {kills} kills in {i} rounds");
        // From the second round on, a seeded fifth of the stored artifacts goes (data file and
        // record together, as a clean eviction) so that the kill lands in real work, not only
        // in cache hits.
        if i > 0 {
            for p in walk(&store) {
                let mut record = p.clone().into_os_string();
                record.push(".json");
                let record = PathBuf::from(record);
                if record.is_file() && rng.below(5) == 0 {
                    fs::remove_file(&p).unwrap();
                    fs::remove_file(&record).unwrap();
                }
            }
            let _ = fs::remove_dir_all(&results);
        }
        let at = Duration::from_millis(rng.below(warm.as_millis() as u64 * 6 / 10 + 1));
        kills += usize::from(s.run(&store, &results, Some(at)));
        s.run(&store, &results, None);
        let report = fs::read(results.join("report.json")).unwrap();
        assert!(
            report == expected,
            "round {i} (killed at {at:?}): report.json differs"
        );
        let problems = ArtifactStore::new(&store).audit().unwrap();
        assert!(problems.is_empty(), "round {i}: {problems:#?}");
        let temps = [temp_files(&store), temp_files(&results)].concat();
        assert!(temps.is_empty(), "round {i}: {temps:?}");
        i += 1;
    }
}

/// Every file under `dir` except lock files.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = fs::read_dir(dir) else {
        return out;
    };
    let mut entries: Vec<_> = entries.flatten().map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            out.extend(walk(&p));
        } else if p.file_name().is_some_and(|n| n != ".lock") {
            out.push(p);
        }
    }
    out
}

#[test]
fn two_runs_at_once_on_one_store_and_a_read_only_store() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(s) = setup(tmp.path()) else { return };
    let store = tmp.path().join("shared-store");
    let runs: Vec<PathBuf> = (0..2)
        .map(|i| tmp.path().join(format!("results-{i}")))
        .collect();
    std::thread::scope(|scope| {
        for results in &runs {
            let (s, store) = (&s, &store);
            scope.spawn(move || s.run(store, results, None));
        }
    });
    let a = fs::read(tmp.path().join("results-0/report.json")).unwrap();
    let b = fs::read(tmp.path().join("results-1/report.json")).unwrap();
    assert!(a == b, "the two concurrent runs' reports differ");
    // And both equal a run alone on a store of its own.
    let alone = tmp.path().join("alone");
    s.run(&alone, &tmp.path().join("results-alone"), None);
    assert!(fs::read(tmp.path().join("results-alone/report.json")).unwrap() == a);
    let problems = ArtifactStore::new(&store).audit().unwrap();
    assert!(problems.is_empty(), "{problems:#?}");
    assert!(temp_files(&store).is_empty());

    // A read-only store: the first write fails, naming the store's folder.
    let ro = tmp.path().join("read-only");
    fs::create_dir(&ro).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        fs::set_permissions(&ro, fs::Permissions::from_mode(0o555)).unwrap();
    }
    let out = s
        .command(STAGES[0], &ro, &tmp.path().join("unused"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert_eq!(
        stderr.trim(),
        format!(
            "error: {}: folder is read-only, cannot write into it: artifact store has no write permission",
            ro.display()
        )
    );
    assert!(
        fs::read_dir(&ro).unwrap().next().is_none(),
        "nothing written"
    );
}
