//! Datasets from their public sources: with no mirror and no `../shared` in sight, `vpr data
//! fetch` downloads the three archives from an HTTP server on 127.0.0.1 (serving the trimmed
//! copies of `../shared/upstream`) into an empty cache, derives every default dataset and
//! verifies it; the result equals the shared copies pixel for pixel. Bad archives and servers
//! give clear errors and leave nothing half-written in the data root or the cache.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use vpr_data::dataset::load_image;
use vpr_data::{Dataset, Gaps, GroundTruth};
use vpr_tests::{FileServer, Serving, serve, shared_dir, vpr_bin};

/// The default datasets and where their shared copies are.
const DATASETS: &[&str] = &[
    "corridor",
    "gardens-point-thumbs",
    "sped-thumbs",
    "essex3in1-thumbs",
    "nordland-trimmed",
    "nordland-trimmed-all",
];

/// A fresh working folder with its own empty data root and cache.
struct Sandbox {
    dir: tempfile::TempDir,
}

impl Sandbox {
    fn new() -> Self {
        Sandbox {
            dir: tempfile::tempdir().unwrap(),
        }
    }

    fn data(&self) -> PathBuf {
        self.dir.path().join("data")
    }

    fn cache(&self) -> PathBuf {
        self.dir.path().join("cache")
    }

    /// `vpr ARGS` with only this sandbox's cache and `server` as the upstream mirror: no data
    /// mirror, no VPR-Bench folder, no shared folder.
    fn vpr(&self, server: &FileServer, args: &[&str]) -> Output {
        Command::new(vpr_bin())
            .arg("--data-root")
            .arg(self.data())
            .arg("--quiet")
            .args(args)
            .current_dir(self.dir.path())
            .env(
                "VPR_MANIFESTS",
                Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests"),
            )
            .env("VPR_CACHE", self.cache())
            .env("VPR_UPSTREAM_MIRROR", &server.url)
            .env("VPR_DOWNLOAD_TIMEOUT", "1")
            .env_remove("VPR_DATA_ROOT")
            .env_remove("VPR_DATA_MIRROR")
            .env_remove("VPR_BENCH_DIR")
            .env_remove("VPR_SHARED")
            .env_remove("XDG_CACHE_HOME")
            .output()
            .expect("vpr runs")
    }

    /// Every file and folder below the sandbox's data root and cache, hidden ones included.
    fn listing(&self) -> Vec<String> {
        let mut out = Vec::new();
        for root in [self.data(), self.cache()] {
            if root.exists() {
                for e in walk(&root) {
                    out.push(
                        e.strip_prefix(self.dir.path())
                            .unwrap()
                            .display()
                            .to_string(),
                    );
                }
            }
        }
        out.sort();
        out
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        out.push(p.clone());
        if p.is_dir() {
            out.extend(walk(&p));
        }
    }
    out
}

fn stdout(out: &Output) -> String {
    assert!(
        out.status.success(),
        "vpr failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

fn stderr_of_failure(out: &Output) -> String {
    assert!(!out.status.success(), "vpr succeeded unexpectedly");
    String::from_utf8(out.stderr.clone()).unwrap()
}

/// Asserts two datasets hold the same images, pixel for pixel, and the same ground truth.
fn assert_same_content(derived: &Path, shared: &Path) {
    let (a, b) = (
        Dataset::open_with(derived, Gaps::Allow).unwrap(),
        Dataset::open_with(shared, Gaps::Allow).unwrap(),
    );
    assert_eq!(a.n_queries(), b.n_queries(), "{}", shared.display());
    assert_eq!(a.n_refs(), b.n_refs(), "{}", shared.display());
    let pairs = a
        .queries()
        .iter()
        .zip(b.queries())
        .chain(a.refs().iter().zip(b.refs()));
    for (x, y) in pairs {
        let (ix, iy) = (load_image(x).unwrap(), load_image(y).unwrap());
        assert_eq!(
            (ix.width(), ix.height(), ix.color()),
            (iy.width(), iy.height(), iy.color()),
            "{} vs {}",
            x.display(),
            y.display()
        );
        assert!(
            ix.as_bytes() == iy.as_bytes(),
            "{} and {} differ in pixels",
            x.display(),
            y.display()
        );
    }
    let gt = |d: &Dataset| {
        let g = GroundTruth::read(d.ground_truth().path()).unwrap();
        (0..g.n_queries())
            .map(|q| g.correct(q).to_vec())
            .collect::<Vec<_>>()
    };
    assert_eq!(gt(&a), gt(&b), "{}", shared.display());
}

#[test]
fn every_default_dataset_derives_from_its_source_pixel_for_pixel() {
    let Some(shared) = shared_dir() else { return };
    let server = serve(&shared.join("upstream"), Serving::Whole);
    let sandbox = Sandbox::new();
    let out = stdout(&sandbox.vpr(&server, &["data", "fetch"]));
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(
        lines,
        [
            "corridor: derived from vpr-bench and verified",
            "gardens-point-thumbs: derived from cohog-results and vpr-bench and verified",
            "sped-thumbs: derived from cohog-results and vpr-bench and verified",
            "essex3in1-thumbs: derived from cohog-results and vpr-bench and verified",
            "nordland-trimmed: derived from seqslam and verified",
            "nordland-trimmed-all: derived from seqslam and verified",
        ]
    );
    for name in &DATASETS[..5] {
        assert_same_content(
            &sandbox.data().join(name),
            &shared.join("datasets").join(name),
        );
    }
    // The route at every frame: 3,576 pairs, ±3 frames, every third frame being nordland-trimmed.
    let all = Dataset::open(&sandbox.data().join("nordland-trimmed-all")).unwrap();
    let trimmed = Dataset::open(&sandbox.data().join("nordland-trimmed")).unwrap();
    assert_eq!((all.n_queries(), all.n_refs()), (3576, 3576));
    assert_eq!(all.ground_truth().correct(0), [0, 1, 2, 3]);
    assert_eq!(
        all.ground_truth().correct(100),
        [97, 98, 99, 100, 101, 102, 103]
    );
    for q in [0, 1, 397, 1191] {
        assert_eq!(
            fs::read(&all.queries()[3 * q]).unwrap(),
            fs::read(&trimmed.queries()[q]).unwrap()
        );
    }
    // Nothing but the datasets, the three downloads and the three unpacked sources.
    let top: Vec<String> = sandbox
        .listing()
        .into_iter()
        .filter(|p| Path::new(p).components().count() == 3)
        .collect();
    let archives = [
        "CoHOG_Results_RAL2019-7c12fb185bfdd7ee6d310464093fc0202d130c57",
        "VPR-Bench-77ad30f3684476717188c67d7f3f66be19f832af",
        "seqslam-38311ace3bec3f4acec10c684fd81e28d02143fd",
    ];
    let mut expected: Vec<String> = archives
        .iter()
        .map(|a| format!("cache/downloads/{a}.tar.gz"))
        .chain(archives.iter().map(|a| format!("cache/upstream/{a}")))
        .chain(DATASETS.iter().map(|d| format!("data/{d}/query")))
        .collect();
    expected.sort();
    let mut got: Vec<String> = top
        .into_iter()
        .filter(|p| !p.starts_with("data/") || p.ends_with("/query"))
        .collect();
    got.sort();
    assert_eq!(got, expected);

    // A second fetch finds everything present and downloads nothing (the server is gone).
    drop(server);
    let gone = serve(&sandbox.dir.path().join("nowhere"), Serving::NotFound);
    let again = stdout(&sandbox.vpr(&gone, &["data", "fetch"]));
    assert_eq!(again.matches("present and verified").count(), 6, "{again}");

    // VPR-Bench's files come from the same archive: SPEDTEST's NetVLAD from the cache gives
    // VPR-Bench's Recall@1 with no VPR_BENCH_DIR set.
    let source = stdout(&sandbox.vpr(&gone, &["data", "source", "vpr-bench"]));
    let dir = sandbox
        .cache()
        .join("upstream/VPR-Bench-77ad30f3684476717188c67d7f3f66be19f832af");
    assert_eq!(source, format!("vpr-bench: {}\n", dir.display()));
    let matrix = sandbox.dir.path().join("netvlad.npy");
    let sped = sandbox.data().join("sped-thumbs");
    stdout(&sandbox.vpr(
        &gone,
        &[
            "similarity",
            "--dataset",
            sped.to_str().unwrap(),
            "--technique",
            "vpr-bench/NetVLAD",
            "--out",
            matrix.to_str().unwrap(),
        ],
    ));
    let recall = stdout(&sandbox.vpr(
        &gone,
        &[
            "recall",
            "--dataset",
            sped.to_str().unwrap(),
            "--similarity",
            matrix.to_str().unwrap(),
            "--json",
        ],
    ));
    assert!(recall.contains("\"recall@1\":0.6787"), "{recall}");
}

/// Rewrites the trimmed CoHOG archive into `dir` with `edit` applied to the bytes of each
/// entry (by its path inside the archive); returns the new archive's path.
fn edited_cohog(shared: &Path, dir: &Path, edit: impl Fn(&str, Vec<u8>) -> Vec<u8>) -> PathBuf {
    let name = "CoHOG_Results_RAL2019-7c12fb185bfdd7ee6d310464093fc0202d130c57.tar.gz";
    let input = fs::File::open(shared.join("upstream").join(name)).unwrap();
    let mut archive = tar::Archive::new(flate2::read::GzDecoder::new(input));
    fs::create_dir_all(dir).unwrap();
    let out = dir.join(name);
    let gz = flate2::write::GzEncoder::new(fs::File::create(&out).unwrap(), Default::default());
    let mut builder = tar::Builder::new(gz);
    for entry in archive.entries().unwrap() {
        let mut entry = entry.unwrap();
        let path = entry.path().unwrap().to_string_lossy().into_owned();
        let mut header = entry.header().clone();
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(&mut entry, &mut bytes).unwrap();
        let bytes = edit(&path, bytes);
        header.set_size(bytes.len() as u64);
        header.set_cksum();
        builder.append(&header, bytes.as_slice()).unwrap();
    }
    builder.into_inner().unwrap().finish().unwrap();
    out
}

#[test]
fn bad_sources_fail_clearly_and_leave_nothing_half_written() {
    let Some(shared) = shared_dir() else { return };
    let sandbox = Sandbox::new();
    let served = sandbox.dir.path().join("served");
    let vpr_bench = "VPR-Bench-77ad30f3684476717188c67d7f3f66be19f832af.tar.gz";
    fs::create_dir_all(&served).unwrap();
    fs::copy(
        shared.join("upstream").join(vpr_bench),
        served.join(vpr_bench),
    )
    .unwrap();
    let cohog = "CoHOG_Results_RAL2019-7c12fb185bfdd7ee6d310464093fc0202d130c57.tar.gz";
    let fetch_gardens = |server: &FileServer| {
        sandbox.vpr(
            server,
            &[
                "data",
                "fetch",
                "--from",
                "upstream",
                "gardens-point-thumbs",
            ],
        )
    };
    // Nothing of gardens-point-thumbs, and no temp or staging folder, is left anywhere; the
    // unpacked VPR-Bench source (complete, reusable) may stay.
    let assert_clean = |what: &str| {
        let left: Vec<String> = sandbox
            .listing()
            .into_iter()
            .filter(|p| {
                !p.starts_with("cache/upstream/VPR-Bench-")
                    && !p.starts_with("cache/downloads/VPR-Bench-")
            })
            .collect();
        let allowed = ["cache", "cache/downloads", "cache/upstream", "data"];
        assert!(
            left.iter().all(|p| allowed.contains(&p.as_str())),
            "{what}: left behind {left:?}"
        );
    };

    // A 404: the error names the URL and the status.
    let server = serve(&served, Serving::Whole);
    let msg = stderr_of_failure(&fetch_gardens(&server));
    assert!(
        msg.contains(&format!(
            "download of {}{cohog} failed: server answered 404",
            server.url
        )),
        "{msg}"
    );
    assert_clean("404");

    // A truncated archive: named, and removed from the cache so the next run downloads again.
    let whole = fs::read(shared.join("upstream").join(cohog)).unwrap();
    fs::write(served.join(cohog), &whole[..whole.len() / 2]).unwrap();
    let msg = stderr_of_failure(&fetch_gardens(&server));
    assert!(
        msg.contains(&format!("downloads/{cohog} is truncated or corrupt")),
        "{msg}"
    );
    assert_clean("truncated archive");

    // A corrupt JPEG inside a good archive: the error names the file in the unpacked source.
    edited_cohog(&shared, &served, |path, bytes| {
        if path.ends_with("Gardens_Point/17.jpg") {
            bytes[..bytes.len() / 3].to_vec()
        } else {
            bytes
        }
    });
    let msg = stderr_of_failure(&fetch_gardens(&server));
    assert!(
        msg.contains("Gardens_Point/17.jpg: cannot decode jpeg"),
        "{msg}"
    );
    assert!(
        !sandbox.data().join("gardens-point-thumbs").exists(),
        "{msg}"
    );
    let data_left: Vec<String> = sandbox
        .listing()
        .into_iter()
        .filter(|p| p.starts_with("data/"))
        .collect();
    assert!(data_left.is_empty(), "{data_left:?}");

    // Content that does not verify (one panel a grey level off): refused by its checksum.
    fs::remove_dir_all(sandbox.cache().join("upstream")).unwrap();
    fs::remove_dir_all(sandbox.cache().join("downloads")).unwrap();
    let recompressed = edited_cohog(&shared, &served, |path, mut bytes| {
        if path.ends_with("Gardens_Point/3.jpg") {
            // One value of the first quantisation table one step up: a valid JPEG that no
            // longer decodes to the published pixels.
            let dqt = bytes.windows(2).position(|w| w == [0xFF, 0xDB]).unwrap();
            bytes[dqt + 5] += 1;
        }
        bytes
    });
    assert!(recompressed.is_file());
    let msg = stderr_of_failure(&fetch_gardens(&server));
    assert!(
        msg.contains("dataset `gardens-point-thumbs` at ")
            && msg.contains("does not match the manifest's bf02343739c7de94"),
        "{msg}"
    );
    assert!(!sandbox.data().join("gardens-point-thumbs").exists());
    drop(server);

    // A server that stalls mid-body: the download gives up within its timeout, naming the URL.
    fs::remove_dir_all(sandbox.cache().join("upstream")).unwrap();
    fs::remove_dir_all(sandbox.cache().join("downloads")).unwrap();
    fs::copy(shared.join("upstream").join(cohog), served.join(cohog)).unwrap();
    let stalling = serve(&served, Serving::Stall { secs: 4 });
    let start = std::time::Instant::now();
    let msg = stderr_of_failure(&fetch_gardens(&stalling));
    assert!(
        msg.contains(&format!("download of {}", stalling.url)) && msg.contains("stalled"),
        "{msg}"
    );
    assert!(start.elapsed().as_secs() < 40, "{:?}", start.elapsed());
    assert_clean("stalled server");
}
