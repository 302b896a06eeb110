//! The check that a machine without `../shared` reproduces the same results: `cargo xtask
//! reproduce` of `default` run twice in sandboxes, once cold from the shared dataset mirror and
//! once with nothing but the three public archives served on 127.0.0.1 (as GitHub would serve
//! them), each with its own data root and results; their `report.json` must be byte-identical.
//! `vpr-bench-spedtest` then runs in the second sandbox from the VPR-Bench files unpacked into
//! its cache.
//!
//! The second run derives its datasets from the archives into an empty data root and cache but
//! shares the first run's artifact store. Every artifact is keyed by the content checksum of
//! the datasets it was computed from (decoded pixels and ground truth, not file bytes), so the
//! check asserts that the second run adds nothing to the store: each key it asks for, built from
//! the derived data, was already there. That is the statement "the public sources give the same
//! data", proved for every stage, at the cost of the data stage alone; a second cold run would
//! only repeat the pipeline's determinism, which the tests check, and doubled CI's longest step.
//!
//! A step of `cargo xtask test` (the release build and one cold run), and `cargo xtask
//! upstream-check` on its own.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread;

use anyhow::{Context as _, Result, bail};

use crate::cmd::Env;
use crate::reproduce::{absolute, setup_and_build, vpr_binary};
use crate::stages::{self, Context};

/// The archives `../shared/upstream` holds, as GitHub names them (`<repo>-<commit>.tar.gz`).
const ARCHIVES: &[&str] = &[
    "VPR-Bench-77ad30f3684476717188c67d7f3f66be19f832af.tar.gz",
    "CoHOG_Results_RAL2019-7c12fb185bfdd7ee6d310464093fc0202d130c57.tar.gz",
    "seqslam-38311ace3bec3f4acec10c684fd81e28d02143fd.tar.gz",
];

/// Variables of the caller's environment that would let a sandbox see the shared data.
const HIDDEN: &[&str] = &[
    "VPR_DATA_ROOT",
    "VPR_DATA_MIRROR",
    "VPR_UPSTREAM_MIRROR",
    "VPR_BENCH_DIR",
    "VPR_SHARED",
    "VPR_ARTIFACTS",
];

/// Runs the check; `shared` is the shared fixtures folder.
pub fn run(root: &Path, shared: &Path) -> Result<()> {
    let upstream = shared.join("upstream");
    for archive in ARCHIVES {
        if !upstream.join(archive).is_file() {
            bail!("{} is missing", upstream.join(archive).display());
        }
    }
    let env = setup_and_build()?;
    let work = root.join("target").join("upstream-check");
    if work.exists() {
        std::fs::remove_dir_all(&work)
            .with_context(|| format!("cannot clear {}", work.display()))?;
    }
    let server = ArchiveServer::start(&upstream)?;
    println!(
        "upstream-check: serving {} at {}",
        upstream.display(),
        server.url
    );

    let mirror = sandbox(root, &work.join("mirror"), "default", &env, |e| {
        e.set("VPR_DATA_MIRROR", absolute(&shared.join("datasets")));
    });
    let from_upstream = |experiment: &str| {
        sandbox(root, &work.join("upstream"), experiment, &env, |e| {
            e.set("VPR_ARTIFACTS", work.join("mirror").join("artifacts"));
            e.set("VPR_CACHE", work.join("upstream").join("cache"));
            e.set("VPR_UPSTREAM_MIRROR", server.url.clone());
        })
    };
    let upstream_run = from_upstream("default");
    let default = stages::experiment("default")?;
    println!("upstream-check: reproduce default from the mirror");
    stages::run_all(&mirror, &default)?;
    let store = work.join("mirror").join("artifacts");
    let before = store_entries(&store)?;
    println!("upstream-check: reproduce default from upstream");
    stages::run_all(&upstream_run, &default)?;
    // A dataset's kept content checksum is found by the stamp of its files (paths, sizes,
    // times), so the derived copies get entries of their own; what they hold must be the
    // mirror's checksums, or every descriptor would be computed again and listed here.
    let added: Vec<_> = store_entries(&store)?
        .difference(&before)
        .filter(|entry| !is_kept_checksum(entry))
        .cloned()
        .collect();
    if !added.is_empty() {
        bail!(
            "default from upstream computed {} artifacts the mirror's run had not, so its data \
             differ from the mirror's: {}",
            added.len(),
            added.join(", ")
        );
    }
    let report = |ctx: &Context| {
        let path = ctx.results.join("report.json");
        std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))
    };
    let bytes = report(&mirror)?;
    if bytes != report(&upstream_run)? {
        bail!(
            "{} and {} differ",
            mirror.results.join("report.json").display(),
            upstream_run.results.join("report.json").display()
        );
    }
    // The digest docs/benchmarks.md quotes, so that a change of report.json shows in the log.
    let digest = hex::encode(<sha2::Sha256 as sha2::Digest>::digest(&bytes));
    println!(
        "upstream-check: report.json is byte-identical from the mirror and from upstream \
         (sha256 {digest})"
    );
    let checked = crate::report_check::check(&mirror.results)?;
    println!("upstream-check: default's report: {checked} intervals, each holding its estimate");
    // resnet-s1, -s2, -s3 and -s2-vlad are outputs of one network, described in one pass.
    let passes = crate::report_check::check_costs(&mirror.results, 1)?;
    println!("upstream-check: default's costs: {passes} shared network passes, each counted once");

    let spedtest = from_upstream("vpr-bench-spedtest");
    stages::run_all(&spedtest, &stages::experiment("vpr-bench-spedtest")?)?;
    let recall = std::fs::read_to_string(spedtest.results.join("recall.json"))?;
    if !recall.contains("\"recall@1\": 0.6787") {
        bail!(
            "vpr-bench-spedtest from the cached VPR-Bench files: NetVLAD's Recall@1 is not 0.6787"
        );
    }
    println!("upstream-check: vpr-bench-spedtest ran from the VPR-Bench files in the cache");
    let checked = crate::report_check::check(&spedtest.results)?;
    println!(
        "upstream-check: vpr-bench-spedtest's report: {checked} intervals, each holding its estimate"
    );
    Ok(())
}

/// Whether a store entry (relative path) is a dataset's kept content checksum
/// (`<dataset>/_dataset/…`, see `vpr_pipeline::Pipeline::open_dataset_dir`).
fn is_kept_checksum(entry: &str) -> bool {
    Path::new(entry)
        .components()
        .nth(1)
        .is_some_and(|c| c.as_os_str() == "_dataset")
}

/// The paths of the files below an artifact store, relative to it.
fn store_entries(store: &Path) -> Result<std::collections::BTreeSet<String>> {
    let mut entries = std::collections::BTreeSet::new();
    let mut pending = vec![store.to_owned()];
    while let Some(dir) = pending.pop() {
        for entry in
            std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))?
        {
            let path = entry?.path();
            if path.is_dir() {
                pending.push(path);
            } else {
                let relative = path.strip_prefix(store).unwrap_or(&path);
                entries.insert(relative.display().to_string());
            }
        }
    }
    Ok(entries)
}

/// A stage context that reads and writes only below `dir` (data root, artifact store,
/// results), with the shared data hidden and `configure` adding what the sandbox may see.
fn sandbox(
    root: &Path,
    dir: &Path,
    experiment: &str,
    env: &Env,
    configure: impl FnOnce(&mut Env),
) -> Context {
    let mut env = env.clone();
    for name in HIDDEN {
        env.remove(name);
    }
    env.set("VPR_ARTIFACTS", dir.join("artifacts"));
    env.set("VPR_MANIFESTS", root.join("data-manifests"));
    configure(&mut env);
    Context {
        experiment: experiment.to_owned(),
        vpr: vpr_binary(root),
        data_root: dir.join("data"),
        bench_dir: None,
        results: dir.join("results").join(experiment),
        env,
    }
}

/// Serves the files of a folder by name over HTTP on 127.0.0.1 until dropped.
struct ArchiveServer {
    url: String,
    server: Arc<tiny_http::Server>,
    thread: Option<thread::JoinHandle<()>>,
}

impl ArchiveServer {
    fn start(dir: &Path) -> Result<Self> {
        let server = tiny_http::Server::http("127.0.0.1:0")
            .map_err(|e| anyhow::anyhow!("cannot listen on 127.0.0.1: {e}"))?;
        let server = Arc::new(server);
        let url = format!("http://{}/", server.server_addr());
        let (srv, dir): (_, PathBuf) = (server.clone(), dir.to_owned());
        let thread = thread::spawn(move || {
            for request in srv.incoming_requests() {
                let name = request.url().trim_start_matches('/').to_owned();
                let file = ARCHIVES
                    .contains(&name.as_str())
                    .then(|| std::fs::File::open(dir.join(&name)).ok())
                    .flatten();
                let _ = match file {
                    Some(f) => request.respond(tiny_http::Response::from_file(f)),
                    None => request.respond(tiny_http::Response::empty(404)),
                };
            }
        });
        Ok(ArchiveServer {
            url,
            server,
            thread: Some(thread),
        })
    }
}

impl Drop for ArchiveServer {
    fn drop(&mut self) {
        self.server.unblock();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_datasets_kept_checksums_are_left_out_of_the_comparison() {
        assert!(is_kept_checksum(
            "corridor/_dataset/content-checksum-ed0e.txt"
        ));
        assert!(is_kept_checksum(
            "corridor/_dataset/content-checksum-ed0e.txt.json"
        ));
        assert!(!is_kept_checksum("corridor/hog/similarity-1234.npy"));
        assert!(!is_kept_checksum("_/default/model-99.safetensors"));
        assert!(!is_kept_checksum("_dataset/x.txt"));
    }
}
