//! Large-map benchmark: synthetic clustered references, queries as noised references (so the
//! truth is known), an HNSW index (usearch) against the exact search in the same run.
//!
//! `cargo bench -p vpr-index --features usearch --bench scale` runs, for each configuration
//! (d = 512 stored f32, d = 4,096 stored i8), child processes of itself, one per step, each
//! reporting its own peak RSS (`VmHWM`): `exact` (every reference scored for every query: the
//! exact top 100 and exact MPF's top-1 with a second, 64-value technique), `build` (the graph,
//! saved), then `search` with the index loaded, once per search expansion, and once
//! memory-mapped (`view()`) at the first: recall@10 of the graph's own top 10 and of its top 100
//! rescored exactly, the fused top-1's agreement with exact MPF when the shortlist is the
//! graph's top 100 (`vpr_fusion::shortlist`), and per-query latency at 1 and 2 threads. Sizes
//! come from `VPR_SCALE_REFS` (default 1,000,000) and `VPR_SCALE_QUERIES` (10,000), a query's
//! noise (a random direction, its length relative to the unit reference's) from
//! `VPR_SCALE_QUERY_NOISE` (1.0: cosine 0.71 with its reference), the graph's parameters from
//! `VPR_SCALE_CONNECTIVITY` (16), `VPR_SCALE_EXPANSION_ADD` (128) and
//! `VPR_SCALE_EXPANSION_SEARCH` (512, or a list such as `512,1024`), the configurations from
//! `VPR_SCALE_CONFIGS` (`512-f32,4096-i8`); the table goes to stdout and
//! `target/scale-bench.json`. With `VPR_SCALE_DIR` set, that folder keeps each configuration's
//! graph, truth and step reports (`4096-i8.build.json`, …) and a rerun skips every step whose
//! report is there, while the build saves a checkpoint every 65,536 references and resumes from
//! it: a million references at d = 4,096 take longer than one sitting. The exact pass's
//! products are the `gemm` crate's, on every thread, as the pipeline's similarity stage
//! computes them.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use ndarray::{Array1, Array2, ArrayView1};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use vpr_descriptors::matching::dot_products;
use vpr_fusion::shortlist::{RowRange, fuse_shortlist_sampled, range_sample};
use vpr_index::usearch::{Open, Quantization, UsearchIndex, UsearchParams};
use vpr_index::{Hit, Metric, RefIndex};

/// The second technique's descriptor length.
const OTHER_DIM: usize = 64;
/// The shortlist's length.
const K: usize = 100;
/// References per cluster.
const CLUSTER: usize = 100;

/// A synthetic map: references in clusters, queries as noised references.
#[derive(Clone, Copy)]
struct Map {
    n_refs: usize,
    n_queries: usize,
    dim: usize,
    /// The query noise's length relative to its reference's.
    query_noise: f32,
}

/// splitmix64 of `x`: any row's values are a pure function of its index, so no step keeps the
/// whole map in memory and every child regenerates the same one.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A value in [-1, 1) from `(stream, row, col)`.
fn noise(stream: u64, row: usize, col: usize) -> f32 {
    let h = mix(stream ^ mix((row as u64) << 20 ^ col as u64));
    ((h >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
}

/// Scales a row to unit length.
fn unit(mut v: Array1<f32>) -> Array1<f32> {
    let n = v.dot(&v).sqrt();
    v.mapv_inplace(|x| x / n);
    v
}

impl Map {
    /// Reference `i` of the technique with `dim` values and `stream`: its cluster's centre plus
    /// an offset, unit length.
    fn reference(&self, stream: u64, dim: usize, i: usize) -> Array1<f32> {
        let c = i / CLUSTER;
        unit(Array1::from_shape_fn(dim, |j| {
            noise(stream, c, j) + noise(stream + 1, i, j)
        }))
    }

    /// The reference query `q` is a noised view of.
    fn truth(&self, q: usize) -> usize {
        (mix(q as u64 ^ 0xABCD) % self.n_refs as u64) as usize
    }

    /// Query `q` of the technique: its (unit) reference plus a random direction of length
    /// `query_noise`, unit length, so its cosine with its reference is
    /// 1 / sqrt(1 + query_noise²) at every `dim`.
    fn query(&self, stream: u64, dim: usize, q: usize) -> Array1<f32> {
        let r = self.reference(stream, dim, self.truth(q));
        let n = unit(Array1::from_shape_fn(dim, |j| noise(stream + 2, q, j)));
        unit(&r + &(n * self.query_noise))
    }

    /// Rows `range` of the references (`stream` 10 the base, 20 the other).
    fn refs(&self, stream: u64, dim: usize, range: std::ops::Range<usize>) -> Array2<f32> {
        let rows: Vec<Array1<f32>> = range
            .into_par_iter()
            .map(|i| self.reference(stream, dim, i))
            .collect();
        stack(&rows, dim)
    }

    /// Every query of the technique.
    fn queries(&self, stream: u64, dim: usize) -> Array2<f32> {
        let rows: Vec<Array1<f32>> = (0..self.n_queries)
            .into_par_iter()
            .map(|q| self.query(stream, dim, q))
            .collect();
        stack(&rows, dim)
    }
}

/// Rows into a matrix.
fn stack(rows: &[Array1<f32>], dim: usize) -> Array2<f32> {
    let mut m = Array2::zeros((rows.len(), dim));
    for (mut out, r) in m.outer_iter_mut().zip(rows) {
        out.assign(r);
    }
    m
}

/// This process's peak resident set, in MiB (`VmHWM`).
fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(f64::NAN, |kib| kib / 1024.0)
}

/// References scored at a time by the exact pass, and generated at a time by the build.
const REF_BLOCK: usize = 8192;
/// References added between a kept build's checkpoints (about ten minutes at d = 4,096 here).
const CHECKPOINT: usize = 8 * REF_BLOCK;

/// The exact pass: every query against every reference, a block of references at a time, in
/// two passes (MPF needs each row's range before it can rank). Writes the exact top `K` of the
/// base and exact MPF's top-1 to `out`.
fn exact(map: Map, out: &Path) -> Value {
    let started = Instant::now();
    let (base_q, other_q) = (map.queries(10, map.dim), map.queries(20, OTHER_DIM));
    let n = map.n_queries;
    let mut top: Vec<Vec<Hit>> = vec![Vec::new(); n];
    let mut ranges = vec![
        [
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::INFINITY,
            f32::NEG_INFINITY
        ];
        n
    ];
    let blocks: Vec<std::ops::Range<usize>> = (0..map.n_refs)
        .step_by(REF_BLOCK)
        .map(|s| s..(s + REF_BLOCK).min(map.n_refs))
        .collect();
    for block in &blocks {
        let (sb, so) = block_products(map, [&base_q, &other_q], block.clone());
        top.par_iter_mut()
            .zip(ranges.par_iter_mut())
            .enumerate()
            .for_each(|(q, (best, range))| {
                for (j, (&s, &t)) in sb.row(q).iter().zip(so.row(q)).enumerate() {
                    range[0] = range[0].min(s);
                    range[1] = range[1].max(s);
                    range[2] = range[2].min(t);
                    range[3] = range[3].max(t);
                    best.push(Hit {
                        ref_idx: block.start + j,
                        score: s,
                    });
                }
                keep_best(best, K);
            });
    }
    let mut fused_best = vec![(f32::NEG_INFINITY, 0usize); n];
    for block in &blocks {
        let (sb, so) = block_products(map, [&base_q, &other_q], block.clone());
        fused_best.par_iter_mut().enumerate().for_each(|(q, best)| {
            let r = ranges[q];
            let (ia, ib) = (1.0 / (r[1] - r[0]), 1.0 / (r[3] - r[2]));
            for (j, (&s, &t)) in sb.row(q).iter().zip(so.row(q)).enumerate() {
                let f = (s - r[0]) * ia + (t - r[2]) * ib;
                if f > best.0 {
                    *best = (f, block.start + j);
                }
            }
        });
    }
    let truth = json!({
        "top": top.iter().map(|h| h.iter().map(|h| h.ref_idx).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "mpf": fused_best.iter().map(|b| b.1).collect::<Vec<_>>(),
    });
    std::fs::write(out, serde_json::to_vec(&truth).unwrap()).unwrap();
    json!({ "exact_seconds": started.elapsed().as_secs_f64(), "exact_peak_rss_mib": peak_rss_mib() })
}

/// Every query's scores against references `block`, the base's and the other technique's,
/// the block's rows regenerated (each pass of [`exact`] regenerates them rather than keep the
/// map).
fn block_products(
    map: Map,
    [base_q, other_q]: [&Array2<f32>; 2],
    block: std::ops::Range<usize>,
) -> (Array2<f32>, Array2<f32>) {
    let (b, o) = (
        map.refs(10, map.dim, block.clone()),
        map.refs(20, OTHER_DIM, block),
    );
    (
        dot_products(base_q.view(), b.view()),
        dot_products(other_q.view(), o.view()),
    )
}

/// Keeps the best `k` hits, best first, ties to the lower index.
fn keep_best(hits: &mut Vec<Hit>, k: usize) {
    let cmp = |a: &Hit, b: &Hit| b.score.total_cmp(&a.score).then(a.ref_idx.cmp(&b.ref_idx));
    if hits.len() > k {
        hits.select_nth_unstable_by(k - 1, cmp);
        hits.truncate(k);
    }
    hits.sort_unstable_by(cmp);
}

/// A number from the environment variable `var`, else `default`.
fn number(var: &str, default: usize) -> usize {
    std::env::var(var)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The search expansions to measure, from `VPR_SCALE_EXPANSION_SEARCH` (a comma-separated
/// list; each is one search step over the same graph), else 512.
fn search_expansions() -> Vec<usize> {
    std::env::var("VPR_SCALE_EXPANSION_SEARCH")
        .ok()
        .map(|v| v.split(',').filter_map(|e| e.trim().parse().ok()).collect())
        .filter(|e: &Vec<usize>| !e.is_empty())
        .unwrap_or_else(|| vec![512])
}

/// The query noise's relative length, from `VPR_SCALE_QUERY_NOISE`, else 1 (a query's cosine
/// with its reference 0.71, with its reference's cluster 0.35).
fn query_noise() -> f32 {
    std::env::var("VPR_SCALE_QUERY_NOISE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1.0)
}

/// The graph's parameters for a storage (the environment's, else the defaults of
/// `vpr index ann`: docs/benchmarks.md).
fn params(quantization: Quantization) -> UsearchParams {
    UsearchParams {
        metric: Metric::Cosine,
        quantization,
        connectivity: number("VPR_SCALE_CONNECTIVITY", 16),
        expansion_add: number("VPR_SCALE_EXPANSION_ADD", 128),
        expansion_search: search_expansions()[0],
    }
}

/// Where a build stands between processes: the references added so far, the seconds their
/// adding took (saves not counted), how many processes have worked on it, and the checkpoint
/// holding them (none before the first).
#[derive(Serialize, Deserialize)]
struct Progress {
    refs: usize,
    seconds: f64,
    processes: usize,
    checkpoint: Option<PathBuf>,
}

/// Builds the graph, inserting references generated a block at a time, and saves it. With
/// `checkpoint` > 0 the graph is saved after every `checkpoint` references (beside `path`, with a
/// progress file naming it) and a build killed part-way resumes from its last checkpoint: a
/// million references at d = 4,096 take longer than one sitting.
fn build(map: Map, quantization: Quantization, path: &Path, checkpoint: usize) -> Value {
    let progress_path = path.with_extension("progress.json");
    let progress: Option<Progress> = std::fs::read(&progress_path)
        .ok()
        .map(|b| serde_json::from_slice(&b).expect("a build's progress file"));
    let (index, mut progress) = match progress {
        Some(p) => {
            // A progress file is written only after its checkpoint.
            let at = p
                .checkpoint
                .as_deref()
                .expect("a progress file names its checkpoint");
            let index = UsearchIndex::open(at, Open::Load).unwrap();
            assert_eq!(index.n_refs(), p.refs, "{}", at.display());
            index.reserve(map.n_refs).unwrap();
            let processes = p.processes + 1;
            (index, Progress { processes, ..p })
        }
        None => {
            let fingerprint = json!({"synthetic": map.dim});
            let index =
                UsearchIndex::with_capacity(map.n_refs, map.dim, params(quantization), fingerprint);
            let start = Progress {
                refs: 0,
                seconds: 0.0,
                processes: 1,
                checkpoint: None,
            };
            (index.unwrap(), start)
        }
    };
    let mut save_seconds = 0.0;
    let mut since = 0;
    // usearch takes its vectors one by one; the rows are generated in blocks and dropped.
    for start in (progress.refs..map.n_refs).step_by(REF_BLOCK) {
        let started = Instant::now();
        let end = (start + REF_BLOCK).min(map.n_refs);
        index
            .add_rows(start, map.refs(10, map.dim, start..end).view())
            .unwrap();
        progress.seconds += started.elapsed().as_secs_f64();
        since += end - start;
        if checkpoint > 0 && since >= checkpoint && end < map.n_refs {
            let saving = Instant::now();
            let at = path.with_extension(format!("at-{end}.usearch"));
            index.save(&at).unwrap();
            let old = progress.checkpoint.replace(at);
            progress.refs = end;
            write_json(&progress_path, &progress);
            if let Some(old) = old {
                remove_index(&old);
            }
            save_seconds += saving.elapsed().as_secs_f64();
            since = 0;
        }
    }
    index.save(path).unwrap();
    if let Some(at) = &progress.checkpoint {
        remove_index(at);
        std::fs::remove_file(&progress_path).unwrap();
    }
    json!({
        "build_seconds": progress.seconds,
        "build_processes": progress.processes,
        "checkpoint_save_seconds_last_process": save_seconds,
        "index_mib": std::fs::metadata(path).unwrap().len() as f64 / (1 << 20) as f64,
        "build_peak_rss_mib": peak_rss_mib(),
    })
}

/// Removes a saved index and its record.
fn remove_index(path: &Path) {
    std::fs::remove_file(path).unwrap();
    std::fs::remove_file(vpr_index::usearch::record_path(path)).unwrap();
}

/// Latency percentiles (ms) of one search per query, `threads` searching at once.
fn latencies(index: &UsearchIndex, queries: &Array2<f32>, threads: usize) -> Value {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let mut ms: Vec<f64> = pool.install(|| {
        (0..queries.nrows())
            .into_par_iter()
            .map(|q| {
                let one = queries.slice(ndarray::s![q..q + 1, ..]);
                let started = Instant::now();
                let hits = index.search(one, K).unwrap();
                std::hint::black_box(hits);
                started.elapsed().as_secs_f64() * 1e3
            })
            .collect()
    });
    ms.sort_by(f64::total_cmp);
    let at = |p: f64| ms[((ms.len() as f64 * p) as usize).min(ms.len() - 1)];
    json!({ "p50": at(0.50), "p95": at(0.95), "p99": at(0.99) })
}

/// Searches the saved graph (loaded or viewed): recall, fused agreement, latency, peak RSS.
fn search(map: Map, path: &Path, how: Open, truth: &Path, expansion: usize) -> Value {
    let truth: Value = serde_json::from_slice(&std::fs::read(truth).unwrap()).unwrap();
    let index = UsearchIndex::open(path, how).unwrap();
    index.set_expansion_search(expansion);
    let (base_q, other_q) = (map.queries(10, map.dim), map.queries(20, OTHER_DIM));
    let hits = index.search(base_q.view(), K).unwrap();
    let exact_top = |q: usize| -> Vec<usize> {
        truth["top"][q].as_array().unwrap()[..10]
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect()
    };
    let overlap = |found: &[Hit], q: usize| {
        let t = exact_top(q);
        found
            .iter()
            .take(10)
            .filter(|h| t.contains(&h.ref_idx))
            .count()
    };
    let raw: usize = hits.iter().enumerate().map(|(q, h)| overlap(h, q)).sum();
    let (mut rescored_found, mut agree, mut certified) = (0usize, 0usize, 0usize);
    for (q, h) in hits.iter().enumerate() {
        // The shortlist's base rows and the other technique's, fetched by reference and scored
        // exactly, then fused.
        let refs: Vec<usize> = h.iter().map(|h| h.ref_idx).collect();
        let base_rows = stack(
            &refs
                .iter()
                .map(|&i| map.reference(10, map.dim, i))
                .collect::<Vec<_>>(),
            map.dim,
        );
        let base: Array1<f32> = base_rows.dot(&base_q.row(q));
        let mut order: Vec<usize> = (0..refs.len()).collect();
        order.sort_by(|&a, &b| base[b].total_cmp(&base[a]).then(refs[a].cmp(&refs[b])));
        let sorted: Vec<usize> = order.iter().map(|&i| refs[i]).collect();
        rescored_found += sorted
            .iter()
            .take(10)
            .filter(|r| exact_top(q).contains(r))
            .count();
        let a: Array1<f32> = order.iter().map(|&i| base[i]).collect();
        let b: Array1<f32> = sorted
            .iter()
            .map(|&i| map.reference(20, OTHER_DIM, i).dot(&other_q.row(q)))
            .collect();
        let rows: [ArrayView1<'_, f32>; 2] = [a.view(), b.view()];
        // As `vpr localize --ann` does: each technique normalised by its scores over the
        // shortlist and the map's range sample.
        let sample = range_sample(map.n_refs);
        let range_of = |stream: u64, dim: usize, query: ArrayView1<'_, f32>, own: &Array1<f32>| {
            sample
                .iter()
                .map(|&i| map.reference(stream, dim, i).dot(&query))
                .chain(own.iter().copied())
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), s| {
                    (lo.min(s), hi.max(s))
                })
        };
        let sampled = [
            Some(range_of(10, map.dim, base_q.row(q), &a)),
            Some(range_of(20, OTHER_DIM, other_q.row(q), &b)),
        ];
        let ranges = [RowRange::Unknown, RowRange::Unknown];
        let mut fused = Array1::zeros(sorted.len());
        let best = fuse_shortlist_sampled(
            &sorted,
            &rows,
            &ranges,
            &sampled,
            map.n_refs,
            index.is_exact(),
            fused.view_mut(),
        )
        .unwrap()
        .unwrap();
        agree += usize::from(best.ref_idx as u64 == truth["mpf"][q].as_u64().unwrap());
        certified += usize::from(best.certified);
    }
    let n = map.n_queries as f64;
    json!({
        "expansion_search": expansion,
        "recall_at_10": raw as f64 / (10.0 * n),
        "recall_at_10_of_100_rescored": rescored_found as f64 / (10.0 * n),
        "fused_top1_agreement": agree as f64 / n,
        "certified": certified as f64 / n,
        "latency_ms_1_thread": latencies(&index, &base_q, 1),
        "latency_ms_2_threads": latencies(&index, &base_q, 2),
        "search_peak_rss_mib": peak_rss_mib(),
    })
}

/// Runs a step of this benchmark in a child process and returns what it reports.
fn child(args: &[String]) -> Value {
    let out = Command::new(std::env::current_exe().unwrap())
        .arg("--child")
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let Some(at) = args.iter().position(|a| a == "--child") {
        let a = &args[at + 1..];
        let map = Map {
            n_refs: a[1].parse().unwrap(),
            n_queries: a[2].parse().unwrap(),
            dim: a[3].parse().unwrap(),
            query_noise: a[7].parse().unwrap(),
        };
        let quantization = if a[4] == "i8" {
            Quantization::I8
        } else {
            Quantization::F32
        };
        let (path, truth) = (PathBuf::from(&a[5]), PathBuf::from(&a[6]));
        let (expansion, checkpoint) = (a[8].parse().unwrap(), a[9].parse().unwrap());
        let report = match a[0].as_str() {
            "exact" => exact(map, &truth),
            "build" => build(map, quantization, &path, checkpoint),
            "load" => search(map, &path, Open::Load, &truth, expansion),
            _ => search(map, &path, Open::View, &truth, expansion),
        };
        println!("{report}");
        return;
    }
    // `cargo bench` passes `--bench`; nothing else is taken.
    let (n_refs, n_queries) = (
        number("VPR_SCALE_REFS", 1_000_000),
        number("VPR_SCALE_QUERIES", 10_000),
    );
    // A kept folder holds each configuration's graph, truth and step reports, so a run stopped
    // part-way (or a build longer than a sitting) goes on where it was; a step whose report is
    // there is not run again.
    let kept = std::env::var_os("VPR_SCALE_DIR").map(PathBuf::from);
    let scratch = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let dir = kept.clone().unwrap_or_else(|| scratch.path().to_owned());
    std::fs::create_dir_all(&dir).unwrap();
    let checkpoint = if kept.is_some() { CHECKPOINT } else { 0 };
    let (noise, expansions) = (query_noise(), search_expansions());
    let mut all = Vec::new();
    let configs = std::env::var("VPR_SCALE_CONFIGS").unwrap_or_else(|_| "512-f32,4096-i8".into());
    for config in configs.split(',') {
        let (dim, quantization) = config
            .split_once('-')
            .expect("a configuration is DIM-STORAGE");
        let dim: usize = dim.parse().expect("a dimension");
        let p = params(Quantization::F32);
        let setup = json!({
            "refs": n_refs, "queries": n_queries, "dim": dim, "storage": quantization,
            "query_noise": noise, "connectivity": p.connectivity, "expansion_add": p.expansion_add,
        });
        keep_setup(&dir.join(format!("{config}.setup.json")), &setup);
        let path = dir.join(format!("{config}.usearch"));
        let truth = dir.join(format!("{config}.truth.json"));
        let step = |name: &str, expansion: usize| {
            let report = match name {
                "exact" | "build" => dir.join(format!("{config}.{name}.json")),
                _ => dir.join(format!("{config}.{name}-{expansion}.json")),
            };
            if let Ok(bytes) = std::fs::read(&report) {
                eprintln!(
                    "scale bench: d = {dim} {quantization}, {name} kept in {}",
                    report.display()
                );
                return serde_json::from_slice(&bytes).unwrap();
            }
            let a = [
                name,
                &n_refs.to_string(),
                &n_queries.to_string(),
                &dim.to_string(),
                quantization,
                path.to_str().unwrap(),
                truth.to_str().unwrap(),
                &noise.to_string(),
                &expansion.to_string(),
                &checkpoint.to_string(),
            ]
            .map(String::from);
            eprintln!(
                "scale bench: d = {dim} {quantization}, {name} (search expansion {expansion})"
            );
            let value = child(&a);
            if kept.is_some() {
                write_json(&report, &value);
            }
            value
        };
        let (exact, build) = (
            step("exact", p.expansion_search),
            step("build", p.expansion_search),
        );
        let load: Vec<Value> = expansions.iter().map(|&e| step("load", e)).collect();
        let mut report = setup;
        report["exact"] = exact;
        report["build"] = build;
        report["load"] = load.into();
        report["view"] = step("view", p.expansion_search);
        println!("{}", serde_json::to_string_pretty(&report).unwrap());
        all.push(report);
        if kept.is_none() {
            let _ = std::fs::remove_file(&path);
        }
    }
    let target = Path::new(env!("CARGO_TARGET_TMPDIR")).join("../scale-bench.json");
    std::fs::write(&target, serde_json::to_vec_pretty(&all).unwrap()).unwrap();
}

/// Writes a configuration's setup into a kept folder, or checks the one there: a folder's graph
/// and truth serve only the map and graph they were made for.
fn keep_setup(path: &Path, setup: &Value) {
    match std::fs::read(path) {
        Ok(bytes) => {
            let there: Value = serde_json::from_slice(&bytes).unwrap();
            assert_eq!(
                &there,
                setup,
                "{} was made for another setup: use another VPR_SCALE_DIR",
                path.display()
            );
        }
        Err(_) => write_json(path, setup),
    }
}

/// Writes `value` to `path` as JSON, through a temp file renamed into place: a kept folder never
/// holds half a report.
fn write_json(path: &Path, value: &impl Serialize) {
    vpr_data::atomic::write_atomic(path, |w| {
        serde_json::to_writer_pretty(w, value).map_err(std::io::Error::other)
    })
    .unwrap();
}
