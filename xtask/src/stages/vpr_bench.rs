//! Stages of the `vpr-bench-spedtest` experiment: fetch the data, import VPR-Bench's stored
//! similarity matrices, and measure recall for each technique alone and fused with NetVLAD.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use serde_json::{Map, Value};

use super::{Context, is_fresh};
use crate::cmd;
use crate::util::write_atomic;

/// The ten techniques of the VPR-Bench paper whose SPEDTEST outputs VPR-Bench ships.
pub const TECHNIQUES: &[&str] = &[
    "NetVLAD",
    "RegionVLAD",
    "CoHOG",
    "HOG",
    "AlexNet_VPR",
    "AMOSNet",
    "HybridNet",
    "CALC",
    "ap-gem-r101",
    "denseVLAD",
];

/// The technique every other one is fused with.
const FUSION_BASE: &str = "NetVLAD";

/// VPR-Bench's name of the dataset, as in `precomputed_matches/SPEDTEST`.
const BENCH_DATASET: &str = "SPEDTEST";

/// Our dataset with the same queries and references.
const DATASET: &str = "sped-thumbs";

/// Stage `data`: `vpr data fetch`, then `vpr data check`, of the experiment's datasets.
pub fn data(ctx: &Context) -> Result<()> {
    let experiment = ["--experiment", ctx.experiment.as_str()];
    cmd::run(ctx.vpr().args(["data", "fetch"]).args(experiment))?;
    cmd::run(ctx.vpr().args(["data", "check"]).args(experiment))
}

/// Stage `data` of an experiment on VPR-Bench's files: [`data`], and unless `VPR_BENCH_DIR`
/// names them, VPR-Bench's archive unpacked into the cache (`vpr data source vpr-bench`).
pub fn data_and_source(ctx: &Context) -> Result<()> {
    data(ctx)?;
    if ctx.bench_dir.is_none() {
        bench_dir(ctx)?;
    }
    Ok(())
}

/// VPR-Bench's files: `VPR_BENCH_DIR`, else the folder `vpr data source vpr-bench` unpacks
/// VPR-Bench's archive to (and prints as `vpr-bench: DIR`).
fn bench_dir(ctx: &Context) -> Result<PathBuf> {
    if let Some(dir) = &ctx.bench_dir {
        return Ok(dir.clone());
    }
    let mut command = ctx.vpr();
    command.args(["data", "source", "vpr-bench"]);
    let output = cmd::output(&mut command)?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("vpr-bench: "))
        .map(PathBuf::from)
        .with_context(|| format!("`{}` printed no folder", cmd::describe(&command)))
}

/// Stage `import`: each technique's `precomputed_data_corrected.npy` to `similarity/<T>.npy`,
/// skipped when the output is newer than the input.
pub fn import(ctx: &Context) -> Result<()> {
    let out_dir = ctx.results.join("similarity");
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let matches = bench_dir(ctx)?
        .join("precomputed_matches")
        .join(BENCH_DATASET);
    if !matches.is_dir() {
        bail!(
            "VPR-Bench matches not found at {} (set VPR_BENCH_DIR)",
            matches.display()
        );
    }
    for technique in TECHNIQUES {
        let input = matches
            .join(technique)
            .join("precomputed_data_corrected.npy");
        let output = similarity(ctx, technique);
        if is_fresh(&output, &input)? {
            println!("  {technique}: {} is up to date", output.display());
            continue;
        }
        cmd::run(
            ctx.vpr()
                .args(["import", "vpr-bench"])
                .arg(&input)
                .arg("--out")
                .arg(&output),
        )?;
    }
    Ok(())
}

/// Stage `recall`: recall of each technique alone and fused with [`FUSION_BASE`], collected into
/// `recall.json`.
pub fn recall(ctx: &Context) -> Result<()> {
    let dataset = ctx.data_root.join(DATASET);
    let base = similarity(ctx, FUSION_BASE);
    let mut alone = Map::new();
    let mut fused = Map::new();
    println!(
        "  {:<12} {:>9} {:>16}",
        "technique",
        "recall@1",
        format!("+{FUSION_BASE} r@1")
    );
    for technique in TECHNIQUES {
        let own = similarity(ctx, technique);
        let single = measure(ctx, &dataset, &[&own])?;
        // Fusing the base with itself would only repeat its own row.
        let pair = if *technique == FUSION_BASE {
            None
        } else {
            Some(measure(ctx, &dataset, &[&base, &own])?)
        };
        println!(
            "  {technique:<12} {:>9} {:>16}",
            recall_at_1(&single),
            pair.as_ref().map_or_else(|| "-".to_owned(), recall_at_1)
        );
        alone.insert((*technique).to_owned(), single);
        if let Some(pair) = pair {
            fused.insert((*technique).to_owned(), pair);
        }
    }
    let mut report = Map::new();
    report.insert("alone".to_owned(), Value::Object(alone));
    report.insert(format!("fused_with_{FUSION_BASE}"), Value::Object(fused));
    let path = ctx.results.join("recall.json");
    let mut text = serde_json::to_string_pretty(&Value::Object(report))
        .context("cannot serialise the recall report")?;
    text.push('\n');
    write_atomic(&path, text.as_bytes())?;
    println!("  wrote {}", path.display());
    Ok(())
}

/// Where the imported similarity matrix of `technique` goes.
fn similarity(ctx: &Context, technique: &str) -> PathBuf {
    ctx.results
        .join("similarity")
        .join(format!("{technique}.npy"))
}

/// Runs `vpr recall --json` on `dataset` with the given similarity matrices.
fn measure(ctx: &Context, dataset: &Path, similarities: &[&Path]) -> Result<Value> {
    let mut command = ctx.vpr();
    command.arg("recall").arg("--dataset").arg(dataset);
    for similarity in similarities {
        command.arg("--similarity").arg(similarity);
    }
    command.arg("--json");
    let output = cmd::output(&mut command)?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    parse_recall(&stdout)
        .with_context(|| format!("`{}` printed no recall JSON", cmd::describe(&command)))
}

/// The last line of `stdout` that is a JSON object with a `recall@1` field.
fn parse_recall(stdout: &str) -> Result<Value> {
    stdout
        .lines()
        .rev()
        .filter_map(|line| serde_json::from_str::<Value>(line.trim()).ok())
        .find(|value| value.get("recall@1").is_some())
        .with_context(|| format!("expected an object with recall@1, got {:?}", stdout.trim()))
}

/// `recall@1` of a report, for the summary table.
fn recall_at_1(report: &Value) -> String {
    report
        .get("recall@1")
        .and_then(Value::as_f64)
        .map_or_else(|| "?".to_owned(), |value| format!("{value:.4}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_last_recall_object() {
        let stdout = "note\n{\"other\":1}\n{\"recall@1\":0.5,\"recall@5\":0.7,\"recall@10\":0.8,\"queries\":607}\n\n";
        let value = parse_recall(stdout).unwrap();
        assert_eq!(value["queries"], 607);
        assert_eq!(recall_at_1(&value), "0.5000");
        assert!(parse_recall("nothing here\n").is_err());
    }

    /// A stand-in for `vpr` that logs its arguments, writes `--out` files and prints recall JSON.
    const FAKE_VPR: &str = r#"#!/bin/sh
echo "$*" >> "$FAKE_VPR_LOG"
case "$3" in
  import) echo imported > "$7" ;;
  recall) echo 'progress line'; echo '{"recall@1":0.5,"recall@5":0.6,"recall@10":0.7,"queries":607}' ;;
  fail) exit 3 ;;
esac
"#;

    fn fake_context(dir: &Path) -> Context {
        let vpr = dir.join("vpr");
        std::fs::write(&vpr, FAKE_VPR).unwrap();
        crate::util::set_mode(&vpr, 0o755).unwrap();
        let bench = dir.join("bench");
        for technique in TECHNIQUES {
            let folder = bench.join("precomputed_matches/SPEDTEST").join(technique);
            std::fs::create_dir_all(&folder).unwrap();
            std::fs::write(folder.join("precomputed_data_corrected.npy"), b"npy").unwrap();
        }
        let mut env = crate::cmd::Env::default();
        env.set_default("FAKE_VPR_LOG", dir.join("log"));
        Context {
            experiment: "vpr-bench-spedtest".into(),
            vpr,
            data_root: dir.join("data"),
            bench_dir: Some(bench),
            results: dir.join("results/vpr-bench-spedtest"),
            env,
        }
    }

    fn log_lines(dir: &Path) -> Vec<String> {
        std::fs::read_to_string(dir.join("log"))
            .unwrap_or_default()
            .lines()
            .map(str::to_owned)
            .collect()
    }

    #[test]
    fn stages_drive_vpr_and_collect_recall() {
        let dir = tempfile::tempdir().unwrap();
        let ctx = fake_context(dir.path());
        let data_root = ctx.data_root.display().to_string();
        data(&ctx).unwrap();
        assert_eq!(
            log_lines(dir.path()),
            [
                format!("--data-root {data_root} data fetch --experiment vpr-bench-spedtest"),
                format!("--data-root {data_root} data check --experiment vpr-bench-spedtest")
            ]
        );

        import(&ctx).unwrap();
        let imports = log_lines(dir.path()).len() - 2;
        assert_eq!(imports, TECHNIQUES.len());
        assert!(log_lines(dir.path())[2].ends_with("/similarity/NetVLAD.npy"));
        // Outputs newer than their inputs are not imported again.
        import(&ctx).unwrap();
        assert_eq!(log_lines(dir.path()).len() - 2, TECHNIQUES.len());

        recall(&ctx).unwrap();
        let text = std::fs::read_to_string(ctx.results.join("recall.json")).unwrap();
        let report: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(report["alone"].as_object().unwrap().len(), TECHNIQUES.len());
        assert_eq!(
            report["fused_with_NetVLAD"].as_object().unwrap().len(),
            TECHNIQUES.len() - 1
        );
        assert_eq!(report["fused_with_NetVLAD"]["HOG"]["queries"], 607);
        let fused_hog = log_lines(dir.path())
            .into_iter()
            .find(|line| line.contains("/NetVLAD.npy") && line.contains("/HOG.npy"))
            .unwrap();
        let similarity = ctx.results.join("similarity");
        assert!(fused_hog.ends_with(&format!(
            "recall --dataset {data_root}/sped-thumbs --similarity {0}/NetVLAD.npy --similarity {0}/HOG.npy --json",
            similarity.display()
        )), "{fused_hog}");
    }

    #[test]
    fn a_failing_vpr_fails_the_stage_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let ctx = fake_context(dir.path());
        let stages = vec![super::super::Stage::new("boom", |ctx: &Context| {
            cmd::run(ctx.vpr().arg("fail"))
        })];
        let message = format!("{:#}", super::super::run_all(&ctx, &stages).unwrap_err());
        assert!(message.starts_with("stage boom failed: `"), "{message}");
        assert!(
            message.ends_with(" fail` failed: exit status: 3"),
            "{message}"
        );
    }

    #[test]
    fn missing_bench_dir_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut ctx = fake_context(dir.path());
        ctx.bench_dir = Some(dir.path().join("nowhere"));
        let message = format!("{:#}", import(&ctx).unwrap_err());
        assert!(
            message.starts_with("VPR-Bench matches not found at "),
            "{message}"
        );
    }

    #[test]
    fn ten_techniques_including_the_fusion_base() {
        assert_eq!(TECHNIQUES.len(), 10);
        assert!(TECHNIQUES.contains(&FUSION_BASE));
    }
}
