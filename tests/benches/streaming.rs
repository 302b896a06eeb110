//! Resource bounds: a dataset of 50,000 reference images streamed through description
//! (`vpr_descriptors::describe_blocks` into a `.npy` file) and multi-process fusion
//! (`vpr_fusion::fuse_top_k` over similarity rows computed a block of queries at a time from
//! the stored descriptors), with the peak resident memory (VmHWM) of every block size measured
//! in a process of its own, beside the same work done on whole in-memory matrices.
//!
//! `cargo bench -p vpr-tests --bench streaming` writes the images once (PNG files in a temp
//! folder), prints one line per run (mode, block sizes, peak RSS, seconds, the best reference
//! of a few queries, which must agree across runs), then lets criterion time the streamed fusion.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use criterion::{Criterion, criterion_group};
use image::{GrayImage, Luma};
use ndarray::{Array2, ArrayView2, s};
use vpr_data::atomic::write_atomic;
use vpr_data::dataset::load_image;
use vpr_data::npy::{MatrixReader, f32_matrix_header};
use vpr_descriptors::hog::HogParams;
use vpr_descriptors::sad::SadParams;
use vpr_descriptors::{Technique, describe_all, describe_blocks};
use vpr_fusion::RowSource;

/// Reference images in the dataset.
const N_REFS: usize = 50_000;
/// Queries fused against them (images of their own, near every 200th reference).
const N_QUERIES: usize = 250;
/// Best references printed per run: the first queries'.
const SHOWN: usize = 4;

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// A 48×32 grey image, seeded by `i`: a pattern that drifts slowly with `i`, so that nearby
/// references look alike, plus a few pixels of per-image detail.
fn image(i: usize, query: bool) -> GrayImage {
    let (i, q) = (i as u32, u32::from(query));
    GrayImage::from_fn(48, 32, |x, y| {
        let drift = (x * 5 + y * 3 + i / 7) % 200;
        let detail = (x * 13 + y * 29 + i * 31 + q * 17) % 23;
        Luma([(drift + detail) as u8])
    })
}

/// Writes the dataset's images under `dir` (once), returning the reference and query paths.
fn dataset(dir: &Path) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let refs: Vec<PathBuf> = (0..N_REFS)
        .map(|i| dir.join(format!("ref/{i:06}.png")))
        .collect();
    let queries: Vec<PathBuf> = (0..N_QUERIES)
        .map(|i| dir.join(format!("query/{i:06}.png")))
        .collect();
    if !dir.join("done").is_file() {
        fs::create_dir_all(dir.join("ref")).unwrap();
        fs::create_dir_all(dir.join("query")).unwrap();
        for (i, p) in refs.iter().enumerate() {
            image(i, false).save(p).unwrap();
        }
        for (i, p) in queries.iter().enumerate() {
            image(200 * i + 3, true).save(p).unwrap();
        }
        fs::write(dir.join("done"), "").unwrap();
    }
    (refs, queries)
}

/// The two techniques fused: SAD (64×32, 2048 values) and HOG at a working size of 64.
fn techniques() -> Vec<Box<dyn Technique>> {
    vec![
        Box::new(SadParams::default().validate().unwrap()),
        Box::new(HogParams { size: 64 }.validate().unwrap()),
    ]
}

fn load(paths: &[PathBuf]) -> impl Fn(usize) -> Result<image::DynamicImage, BoxError> + Sync + '_ {
    |i| Ok(load_image(&paths[i])?)
}

/// Describes `paths` into a `.npy` file `block` images at a time.
fn describe_to_file(t: &dyn Technique, paths: &[PathBuf], block: usize, out: &Path) {
    write_atomic(out, |w| {
        w.write_all(&f32_matrix_header(paths.len(), t.dim()))?;
        describe_blocks(t, paths.len(), block, load(paths), &|| {}, |_, rows| {
            for v in rows {
                w.write_all(&v.to_le_bytes())?;
            }
            Ok(())
        })
        .map_err(std::io::Error::other)
    })
    .unwrap();
}

/// Similarity rows of a technique computed on demand: the queries' descriptors in memory, the
/// references' read from their file `ref_block` rows at a time.
struct SimilaritySource<'a> {
    technique: &'a dyn Technique,
    queries: Array2<f32>,
    refs: MatrixReader,
    ref_block: usize,
}

impl RowSource for SimilaritySource<'_> {
    type Error = BoxError;
    fn n_rows(&self) -> usize {
        self.queries.nrows()
    }
    fn n_cols(&self) -> usize {
        self.refs.rows()
    }
    fn read_rows(&mut self, start: usize, len: usize) -> Result<Array2<f32>, BoxError> {
        let q = self.queries.slice(s![start..start + len, ..]);
        let mut rows = Array2::<f32>::zeros((len, self.refs.rows()));
        let mut r = 0;
        while r < self.refs.rows() {
            let block = self.refs.read_rows(r, self.ref_block)?;
            let sim = self.technique.similarity(q, block.view())?;
            rows.slice_mut(s![.., r..r + block.nrows()]).assign(&sim);
            r += block.nrows();
        }
        Ok(rows)
    }
}

/// Describes the references of both techniques `block` images at a time into files in `work`.
fn describe_refs(data: &Path, work: &Path, block: usize) {
    let (refs, _) = dataset(data);
    for (k, t) in techniques().iter().enumerate() {
        describe_to_file(
            t.as_ref(),
            &refs,
            block,
            &work.join(format!("refs-{k}.npy")),
        );
    }
}

/// Fuses the queries against the described references, `query_block` queries at a time (the
/// references read `ref_block` rows at a time); the best reference of every query.
fn fuse_from_files(
    data: &Path,
    work: &Path,
    ref_block: usize,
    query_block: usize,
) -> Vec<Option<usize>> {
    let (_, queries) = dataset(data);
    let ts = techniques();
    let mut sources: Vec<SimilaritySource<'_>> = ts
        .iter()
        .enumerate()
        .map(|(k, t)| SimilaritySource {
            technique: t.as_ref(),
            queries: describe_all(t.as_ref(), queries.len(), load(&queries), &|| {}).unwrap(),
            refs: MatrixReader::open(&work.join(format!("refs-{k}.npy"))).unwrap(),
            ref_block,
        })
        .collect();
    vpr_fusion::fuse_top_k(&mut sources, query_block, 5)
        .unwrap()
        .best()
}

/// Streams both techniques: describes the references `block` images at a time into files in
/// `work`, then fuses `query_block` queries at a time.
fn streamed(data: &Path, work: &Path, block: usize, query_block: usize) -> Vec<Option<usize>> {
    describe_refs(data, work, block);
    fuse_from_files(data, work, block, query_block)
}

/// The same with whole matrices: every descriptor and both Q×R matrices in memory at once.
fn in_memory(data: &Path) -> Vec<Option<usize>> {
    let (refs, queries) = dataset(data);
    let matrices: Vec<Array2<f32>> = techniques()
        .iter()
        .map(|t| {
            let r = describe_all(t.as_ref(), refs.len(), load(&refs), &|| {}).unwrap();
            let q = describe_all(t.as_ref(), queries.len(), load(&queries), &|| {}).unwrap();
            t.similarity(q.view(), r.view()).unwrap()
        })
        .collect();
    let views: Vec<ArrayView2<'_, f32>> = matrices.iter().map(|m| m.view()).collect();
    vpr_fusion::fused_argmax(&views)
        .unwrap()
        .into_iter()
        .map(Some)
        .collect()
}

/// This process's peak resident set (VmHWM) in MiB.
fn peak_rss_mib() -> f64 {
    let status = fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// A child's run: `mode` is `memory` or `stream:BLOCK:QUERY_BLOCK`.
fn child(mode: &str, data: &Path) {
    let work = tempfile::tempdir().unwrap();
    let start = Instant::now();
    let best = match mode.split(':').collect::<Vec<_>>().as_slice() {
        ["memory"] => in_memory(data),
        ["stream", b, q] => streamed(data, work.path(), b.parse().unwrap(), q.parse().unwrap()),
        _ => panic!("unknown mode {mode}"),
    };
    let shown: Vec<String> = best[..SHOWN]
        .iter()
        .map(|b| b.map_or("-".into(), |b| b.to_string()))
        .collect();
    println!(
        "{mode} {:.1} {:.2} {}",
        peak_rss_mib(),
        start.elapsed().as_secs_f64(),
        shown.join(",")
    );
}

fn bench(c: &mut Criterion) {
    let data = std::env::temp_dir().join(format!("vpr-streaming-{N_REFS}"));
    let (refs, _) = dataset(&data);
    let exe: PathBuf = std::env::current_exe().unwrap();
    println!(
        "{} reference and {N_QUERIES} query images (48x32 PNG) in {}; sad (2048 values) and hog-64 fused",
        refs.len(),
        data.display()
    );
    println!(
        "mode | describe block (images) | fused block (queries) | peak RSS MiB | seconds | best refs of queries 0..{SHOWN}"
    );
    let mut answers = Vec::new();
    for mode in [
        "memory",
        "stream:256:8",
        "stream:1024:32",
        "stream:4096:128",
    ] {
        let out = Command::new(&exe)
            .env("VPR_STREAM_CHILD", mode)
            .env("VPR_STREAM_DATA", &data)
            .output()
            .unwrap();
        let line = String::from_utf8_lossy(&out.stdout);
        let f: Vec<&str> = line.split_whitespace().collect();
        assert!(
            f.len() == 4,
            "child {mode} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let parts: Vec<&str> = f[0].split(':').collect();
        let (b, q) = match parts.as_slice() {
            ["stream", b, q] => (*b, *q),
            _ => ("all", "all"),
        };
        println!("{} | {b} | {q} | {} | {} | {}", parts[0], f[1], f[2], f[3]);
        answers.push(f[3].to_owned());
    }
    assert!(
        answers.windows(2).all(|w| w[0] == w[1]),
        "streamed and in-memory fusion disagree: {answers:?}"
    );
    // Criterion times the streamed fusion alone (the references described once, 1024 at a
    // time): 250 queries against 50,000 references, 32 queries at a time.
    let work = tempfile::tempdir().unwrap();
    describe_refs(&data, work.path(), 1024);
    let mut group = c.benchmark_group("stream-50k");
    group.sample_size(10);
    group.bench_function("fuse/refs-1024/queries-32", |b| {
        b.iter(|| fuse_from_files(&data, work.path(), 1024, 32))
    });
    group.finish();
}

criterion_group!(benches, bench);

fn main() {
    if let Ok(mode) = std::env::var("VPR_STREAM_CHILD") {
        let data = PathBuf::from(std::env::var_os("VPR_STREAM_DATA").unwrap());
        child(&mode, &data);
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
