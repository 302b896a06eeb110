//! End to end through the experiment stages on real data: `vpr labels`, `vpr train`,
//! `vpr predict`, `vpr evaluate` and `vpr report` on a small experiment (HOG base, SAD and
//! CoHOG candidates, two combined datasets and one unseen), then reported cells recomputed from
//! the stored artifacts and the report checked to be byte-identical when made again; last the
//! online path (`vpr index build`, `vpr localize`) against the offline figures.

use std::fs;
use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2};
use vpr_data::npy::read_array;
use vpr_tests::{run_vpr, shared_dir, shortlist_counts, vpr_command};

const EXPERIMENT: &str = r#"
name = "small"
datasets = [
    { name = "corridor", role = "combined" },
    { name = "gardens-point-thumbs", role = "combined" },
    { name = "essex3in1-thumbs", role = "unseen" },
]
base = "hog-128"
candidates = ["sad", "cohog-128"]
[classifier]
pca_dims = 32
seed = 7
"#;

/// The one artifact under `dir` whose name starts with `kind-` and ends with `.ext`.
fn artifact(dir: &Path, kind: &str, ext: &str) -> PathBuf {
    let found: Vec<PathBuf> = fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with(&format!("{kind}-")) && name.ends_with(&format!(".{ext}"))
        })
        .collect();
    assert_eq!(found.len(), 1, "{kind} in {}: {found:?}", dir.display());
    found[0].clone()
}

#[test]
fn every_stage_then_report_cells_recomputed_from_the_artifacts() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let exp = tmp.path().join("small.toml");
    fs::write(&exp, EXPERIMENT).unwrap();
    let data_root = shared.join("datasets");
    let common = [
        "--data-root",
        data_root.to_str().unwrap(),
        "--artifacts",
        "artifacts",
        "--quiet",
    ];
    let exp_path = exp.to_str().unwrap().to_owned();
    let with = |cmd: &[&'static str]| -> Vec<String> {
        common
            .iter()
            .chain(cmd)
            .map(|s| s.to_string())
            .chain(["--experiment".to_owned(), exp_path.clone()])
            .collect()
    };
    let run = |cmd: &[&'static str]| {
        let args = with(cmd);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        run_vpr(&args, tmp.path()).stdout
    };

    // The preflight finds everything, then the similarity stage is killed part-way and run
    // again: it continues from what the store kept, and what it ends with equals a clean run.
    let ready = String::from_utf8(run(&["experiment", "check"])).unwrap();
    assert_eq!(ready.trim(), "ready");
    let args = with(&["experiment", "similarity"]);
    let mut child = std::process::Command::new(vpr_tests::vpr_bin())
        .args(&args)
        .current_dir(tmp.path())
        .env(
            "VPR_MANIFESTS",
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests"),
        )
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    child.kill().unwrap();
    child.wait().unwrap();
    run(&["experiment", "similarity"]);
    let resumed = fs::read(artifact(
        &tmp.path().join("artifacts/gardens-point-thumbs/cohog-128"),
        "similarity",
        "npy",
    ))
    .unwrap();
    let clean = tmp.path().join("clean.npy");
    run_vpr(
        &[
            "--quiet",
            "--artifacts",
            "clean-artifacts",
            "similarity",
            "--allow-gaps",
            "--dataset",
            data_root.join("gardens-point-thumbs").to_str().unwrap(),
            "--technique",
            "cohog-128",
            "--out",
            clean.to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(
        fs::read(&clean).unwrap() == resumed,
        "the resumed matrix differs from a clean one"
    );

    let labels = run(&["labels", "--json"]);
    let labels: serde_json::Value = serde_json::from_slice(&labels).unwrap();
    let curated_train: u64 = labels
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["table_one"]["curated"]["train"].as_u64().unwrap())
        .sum();
    assert_eq!(
        labels[2]["table_one"]["all"]["test"], 210,
        "essex is test only"
    );

    // Two seeds: the deployed model (the experiment's seed, 7) and one more for ours' spread.
    let out = String::from_utf8(run(&["train", "--seeds", "2"])).unwrap();
    assert!(
        out.starts_with(&format!("trained on {curated_train} queries")),
        "{out}"
    );
    assert!(
        out.contains("\nseed 7: stopped after ") && out.contains("\nseed 8: stopped after "),
        "{out}"
    );
    let model = tmp.path().join(
        out.lines()
            .next()
            .and_then(|l| l.split_once("; model "))
            .map(|(_, path)| path)
            .unwrap_or_else(|| panic!("no model path in {out}")),
    );
    let models = fs::read_dir(tmp.path().join("artifacts/_/small"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".safetensors")
        })
        .count();
    assert_eq!(models, 2, "one model per seed");
    let first = fs::read(&model).unwrap();
    // With unchanged inputs training is skipped; forced, the same seed writes the same bytes.
    let again = String::from_utf8(run(&["train", "--seeds", "2"])).unwrap();
    assert!(again.starts_with("model up to date: "), "{again}");
    // A third seed is trained alone, the stored two kept.
    let third = String::from_utf8(run(&["train", "--seeds", "3"])).unwrap();
    assert!(
        third.contains("seed 7: up to date") && third.contains("seed 9: stopped"),
        "{third}"
    );
    run(&["train", "--force", "--seeds", "2"]);
    assert!(
        fs::read(&model).unwrap() == first,
        "retraining changed the model"
    );

    let predicted = run(&["predict", "--json"]);
    let results: serde_json::Value = serde_json::from_slice(&predicted).unwrap();
    let expected_tests = [
        ("corridor", 111 - 88),
        ("gardens-point-thumbs", 200 - 160),
        ("essex3in1-thumbs", 210),
    ];
    for (r, (name, tests)) in results.as_array().unwrap().iter().zip(expected_tests) {
        assert_eq!(r["dataset"], name);
        assert_eq!(r["test_queries"], tests);
        // Recompute "ours", "base" and "oracle" from the stored labels and predictions.
        let ds_dir = tmp.path().join("artifacts").join(name);
        let pairs: Array2<u8> =
            read_array(&artifact(&ds_dir.join("labels"), "pairs", "npy")).unwrap();
        let alone: Array2<u8> =
            read_array(&artifact(&ds_dir.join("labels"), "alone", "npy")).unwrap();
        let chosen: Array1<i64> =
            read_array(&artifact(&ds_dir.join("small"), "predictions", "npy")).unwrap();
        let n = pairs.nrows();
        assert_eq!(chosen.len(), n);
        let test = (n - tests)..n;
        let share = |hit: &dyn Fn(usize) -> bool| {
            test.clone().filter(|&q| hit(q)).count() as f64 / tests as f64
        };
        let ours = share(&|q| pairs[[q, chosen[q] as usize]] == 1);
        let base = share(&|q| alone[[q, 0]] == 1);
        let oracle = share(&|q| pairs.row(q).iter().any(|&v| v == 1));
        // serde_json's float parsing may be one ulp off the printed value.
        let close = |key: &str, v: f64| {
            assert!((r[key].as_f64().unwrap() - v).abs() < 1e-12, "{name} {key}")
        };
        close("ours", ours);
        close("base", base);
        close("oracle", oracle);
        assert!(ours <= oracle);
        let shares: f64 = r["chosen_share"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s[1].as_f64().unwrap())
            .sum();
        assert!((shares - 1.0).abs() < 1e-9);
    }

    // evaluate → report.json and costs.json; report renders them.
    // Evaluating more seeds than were trained names the missing model and how to train it.
    let args = with(&["evaluate", "--out", "results", "--seeds", "4"]);
    let out = vpr_command(&args, tmp.path()).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("with seed 10") && stderr.contains("vpr train --experiment"),
        "{stderr}"
    );
    run(&["evaluate", "--out", "results", "--seeds", "3"]);
    let report_bytes = fs::read(tmp.path().join("results/report.json")).unwrap();
    let report: serde_json::Value = serde_json::from_slice(&report_bytes).unwrap();
    let tables = report["table_two"]["tables"].as_array().unwrap();
    assert_eq!(
        (&tables[0]["queries"], &tables[1]["queries"]),
        (&"all".into(), &"curated".into())
    );
    // Every Recall@1 and every difference lies in its interval; ours has its three seeds; the
    // curated rows count no more queries, and the oracle localises every curated one.
    for (t, table) in tables.iter().enumerate() {
        for row in table["rows"].as_array().unwrap() {
            for cell in row["cells"].as_array().unwrap() {
                let r1 = cell["recall"][0].as_f64().unwrap();
                let i = &cell["recall_at_1_interval"];
                assert!(
                    i["low"].as_f64().unwrap() <= r1 && r1 <= i["high"].as_f64().unwrap(),
                    "{row}"
                );
                if t == 1 && cell["strategy"] == "oracle" {
                    assert_eq!(r1, 1.0, "{row}");
                }
            }
            let comparisons = row["comparisons"].as_array().unwrap();
            assert_eq!(comparisons.len(), 4, "{row}");
            for c in comparisons {
                let d = c["difference"].as_f64().unwrap();
                let i = &c["interval"];
                assert!(
                    i["low"].as_f64().unwrap() <= d && d <= i["high"].as_f64().unwrap(),
                    "{c}"
                );
            }
            assert_eq!(
                row["ours_seeds"]["recall_at_1"].as_array().unwrap().len(),
                3,
                "{row}"
            );
            assert!(row["abstention"].as_f64().is_some(), "{row}");
        }
    }
    assert!(report["table_two"]["gate"]["threshold"].as_f64().is_some());
    // Table I's curated test column (from the labels) counts the queries of the curated
    // Table II's rows (from the fused matrices).
    for (i, d) in report["datasets"].as_array().unwrap().iter().enumerate() {
        assert_eq!(
            d["table_one"]["curated"]["test"], tables[1]["rows"][i]["test_queries"],
            "{}",
            d["name"]
        );
    }
    let rows = tables[0]["rows"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "corridor",
            "gardens-point-thumbs",
            "essex3in1-thumbs",
            "combined",
            "mean"
        ]
    );
    let strategies = [
        "base",
        "best-average-pair",
        "best-dataset-pair",
        "ours",
        "ours-gated",
        "oracle",
        "all-fused",
    ];
    let cell = |row: usize, strategy: &str, n_index: usize| -> f64 {
        let s = strategies.iter().position(|&s| s == strategy).unwrap();
        assert_eq!(rows[row]["cells"][s]["strategy"], strategy);
        rows[row]["cells"][s]["recall"][n_index].as_f64().unwrap()
    };
    // Recall@1 of every strategy matches what predict printed from the labels.
    for (i, r) in results.as_array().unwrap().iter().enumerate() {
        for (key, strategy) in [
            ("base", "base"),
            ("ours", "ours"),
            ("oracle", "oracle"),
            ("all_fused", "all-fused"),
            ("best_average_pair", "best-average-pair"),
        ] {
            assert!(
                (r[key].as_f64().unwrap() - cell(i, strategy, 0)).abs() < 1e-12,
                "{i} {key}"
            );
        }
    }
    // Recall@5 of the base on corridor's test split, recomputed from its stored matrix: a
    // query counts when fewer than five references outscore its best correct one (ties to the
    // lower index).
    let similarity: Array2<f32> = read_array(&artifact(
        &tmp.path().join("artifacts/corridor/hog-128"),
        "similarity",
        "npy",
    ))
    .unwrap();
    let gt = vpr_data::GroundTruth::read(&data_root.join("corridor/ground_truth_new.npy")).unwrap();
    let test = 88..111;
    let hits = test
        .clone()
        .filter(|&q| {
            let row = similarity.row(q);
            gt.correct(q).iter().filter(|&&c| c < row.len()).any(|&c| {
                let better = row
                    .iter()
                    .enumerate()
                    .filter(|&(j, &s)| s > row[c] || (s == row[c] && j < c))
                    .count();
                better < 5
            })
        })
        .count();
    assert!((cell(0, "base", 1) - hits as f64 / test.len() as f64).abs() < 1e-12);
    // The mean row is the mean of the three dataset rows.
    let mean = (0..3).map(|i| cell(i, "ours", 0)).sum::<f64>() / 3.0;
    assert!((cell(4, "ours", 0) - mean).abs() < 1e-12);

    let costs: serde_json::Value =
        serde_json::from_slice(&fs::read(tmp.path().join("results/costs.json")).unwrap()).unwrap();
    for d in costs["datasets"].as_array().unwrap() {
        let ms: Vec<f64> = d["strategies"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["ms"].as_f64().unwrap())
            .collect();
        assert_eq!(ms.len(), 7);
        // Fusing everything runs every technique, so it costs more than the base alone; the
        // gated selector runs the base and the classifier at least.
        assert!(ms[0] > 0.0 && ms[6] > ms[0] && ms[4] > ms[0], "{d}");
    }

    run_vpr(
        &[
            "--quiet",
            "--data-root",
            data_root.to_str().unwrap(),
            "report",
            "--results",
            "results",
        ],
        tmp.path(),
    );
    let md = fs::read_to_string(tmp.path().join("results/report.md")).unwrap();
    // The match panels: three test queries per dataset, their verdicts those of the ground truth.
    let report: serde_json::Value =
        serde_json::from_slice(&fs::read(tmp.path().join("results/report.json")).unwrap()).unwrap();
    let examples = report["examples"].as_array().unwrap();
    assert_eq!(
        examples.len(),
        3 * report["datasets"].as_array().unwrap().len()
    );
    for e in examples {
        let name = e["dataset"].as_str().unwrap();
        let gt = vpr_data::Dataset::open_with(&data_root.join(name), vpr_data::Gaps::Allow)
            .unwrap()
            .ground_truth()
            .clone();
        let q = e["query"].as_u64().unwrap() as usize;
        for (top1, ok) in [("base_top1", "base_correct"), ("ours_top1", "ours_correct")] {
            let r = e[top1].as_u64().unwrap() as usize;
            assert_eq!(e[ok].as_bool().unwrap(), gt.is_correct(q, r), "{e}");
        }
    }
    assert!(md.contains("## What matched"), "{md}");
    assert!(tmp.path().join("results/fig1-matches.png").is_file());
    // The strategies side by side, over a dataset's test queries.
    run(&[
        "viz",
        "strategies",
        "--dataset",
        "essex3in1-thumbs",
        "--out",
        "strategies",
        "--k",
        "2",
        "--limit",
        "3",
    ]);
    let pages = fs::read_dir(tmp.path().join("strategies/pages"))
        .unwrap()
        .count();
    assert_eq!(pages, 3);
    let html = fs::read_to_string(tmp.path().join("strategies/index.html")).unwrap();
    assert!(html.contains("hog-128 | ours | best pair ("), "{html}");
    assert!(
        md.contains("## Table II: Recall@1 on the test splits, all test queries")
            && md.contains("## Table II again: Recall@1 on the test splits, curated test queries")
            && md.contains("At the 0.05 level, ours' mean Recall@1"),
        "{md}"
    );
    assert!(md.contains("| essex3in1-thumbs (own pair:"), "{md}");
    for file in [
        "table1.csv",
        "comparisons.csv",
        "table2.csv",
        "selection.csv",
        "fig2-success.png",
        "fig2-success.svg",
        "fig3-choice.png",
        "fig3-choice.svg",
        "fig4-selection.png",
        "fig4-selection.svg",
    ] {
        assert!(tmp.path().join("results").join(file).is_file(), "{file}");
    }
    assert!(
        md.contains("## Precision–recall of the top-1 retrievals"),
        "{md}"
    );
    let table2 = fs::read_to_string(tmp.path().join("results/table2.csv")).unwrap();
    // Two tables (all, curated) of five rows, seven strategies and four N each.
    assert_eq!(table2.lines().count(), 1 + 2 * 5 * 7 * 4);

    // Made again, on one thread, from the same artifacts: the same bytes.
    let args = with(&["evaluate", "--out", "again", "--seeds", "3"]);
    let out = vpr_command(&args, tmp.path())
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        fs::read(tmp.path().join("again/report.json")).unwrap() == report_bytes,
        "report.json differs between runs"
    );

    // Table II through shortlist fusion, the same experiment otherwise (so the same models and
    // predictions): a shortlist as long as the largest map (essex, 210 references) is MPF's
    // report.json, byte for byte, every fused top-1 certified; one of 20 says what moved.
    let shortlist = |k: usize, out: &str| -> String {
        let text = EXPERIMENT.replace(
            "[classifier]",
            &format!("fusion = \"shortlist:{k}\"\n[classifier]"),
        );
        let path = tmp.path().join(format!("{out}.toml"));
        fs::write(&path, text).unwrap();
        let data_root = data_root.to_str().unwrap();
        let path = path.to_str().unwrap();
        let args = [
            "--data-root",
            data_root,
            "--artifacts",
            "artifacts",
            "evaluate",
            "--out",
            out,
            "--seeds",
            "3",
            "--experiment",
            path,
        ];
        String::from_utf8(run_vpr(&args, tmp.path()).stderr).unwrap()
    };
    let said = shortlist(210, "whole");
    assert!(
        fs::read(tmp.path().join("whole/report.json")).unwrap() == report_bytes,
        "a shortlist of every reference changed report.json"
    );
    assert!(said.contains("covers every reference"), "{said}");
    // Shorter, the report records the fusion and what it said: every pair's and all fused's
    // queries on the three datasets, some certified, the fused Recall@1s no longer all MPF's.
    let said = shortlist(20, "short");
    let (certified, moved) = shortlist_counts(&said);
    let short: serde_json::Value =
        serde_json::from_slice(&fs::read(tmp.path().join("short/report.json")).unwrap()).unwrap();
    let recorded = &short["table_two"]["shortlist"];
    assert_eq!(recorded["fusion"], "shortlist:20");
    assert_eq!(recorded["n_queries"], (111 + 200 + 210) * 3);
    assert_eq!(
        (recorded["certified"].as_u64(), recorded["moved"].as_u64()),
        (Some(certified as u64), Some(moved as u64))
    );
    assert!(certified > 0 && moved > 0, "{said}");
    assert_ne!(short["table_two"]["tables"], report["table_two"]["tables"]);
    // Shorter than Table II's Recall@20, refused.
    let exp = tmp.path().join("nineteen.toml");
    fs::write(
        &exp,
        EXPERIMENT.replace("[classifier]", "fusion = \"shortlist:19\"\n[classifier]"),
    )
    .unwrap();
    let stderr = vpr_tests::fails(
        &[
            "--data-root",
            data_root.to_str().unwrap(),
            "--artifacts",
            "artifacts",
            "evaluate",
            "--out",
            "nineteen",
            "--seeds",
            "3",
            "--experiment",
            exp.to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(
        stderr.contains("shorter than Table II's Recall@20"),
        "{stderr}"
    );

    // The online path on the unseen dataset gives the offline figures exactly: it describes
    // each query afresh with the same techniques and fuses the same rows.
    run(&["index", "build", "--out", "db"]);
    let db = tmp.path().join("db");
    let localize = |extra: &[&str], stdin: &str| -> std::process::Output {
        use std::io::Write as _;
        let mut child = std::process::Command::new(vpr_tests::vpr_bin())
            .args([
                "--data-root",
                data_root.to_str().unwrap(),
                "--quiet",
                "localize",
                "--db",
            ])
            .arg(&db)
            .args(extra)
            .current_dir(tmp.path())
            .env(
                "VPR_MANIFESTS",
                Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests"),
            )
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(stdin.as_bytes())
            .unwrap();
        child.wait_with_output().unwrap()
    };
    let out = localize(
        &["--own-queries", "--compare", "--summary", "online.json"],
        "",
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 210);
    let online: serde_json::Value =
        serde_json::from_slice(&fs::read(tmp.path().join("online.json")).unwrap()).unwrap();
    for (i, strategy) in [(0, "ours"), (1, "best-average-pair"), (2, "all-fused")] {
        let r = online["strategies"][i]["recall_at_1"].as_f64().unwrap();
        assert!((r - cell(2, strategy, 0)).abs() < 1e-12, "{strategy}: {r}");
    }

    // Shortlist fusion online: a shortlist of every reference is MPF's, each top-1 certified;
    // from an HNSW index of the base's references (`vpr index ann`) the lines say no
    // certificate (the index's K need not be the base's true top K), and an index whose
    // record names another technique is refused.
    let online_recall = |extra: &[&str]| -> (f64, Vec<serde_json::Value>) {
        let mut args = vec!["--own-queries", "--summary", "short.json"];
        args.extend(extra);
        let out = localize(&args, "");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let summary: serde_json::Value =
            serde_json::from_slice(&fs::read(tmp.path().join("short.json")).unwrap()).unwrap();
        let lines = String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        (
            summary["strategies"][0]["recall_at_1"].as_f64().unwrap(),
            lines,
        )
    };
    let (recall, lines) = online_recall(&["--fusion", "shortlist:210"]);
    assert!((recall - cell(2, "ours", 0)).abs() < 1e-12, "{recall}");
    assert!(lines.iter().all(|l| l["certified"] == true));
    let mpf: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for (short, mpf) in lines.iter().zip(&mpf) {
        assert_eq!(short["top"], mpf["top"], "{}", short["query"]);
    }
    let ann = tmp.path().join("base.usearch");
    run_vpr(
        &["index", "ann", "--db", "db", "--out", ann.to_str().unwrap()],
        tmp.path(),
    );
    // An approximate shortlist is never certified, even of every reference.
    let (_, lines) = online_recall(&["--fusion", "shortlist:210", "--ann", ann.to_str().unwrap()]);
    assert!(lines.iter().all(|l| l["certified"] == false));
    let (exact_recall, exact_lines) = online_recall(&["--fusion", "shortlist:50"]);
    let (recall, lines) =
        online_recall(&["--fusion", "shortlist:50", "--ann", ann.to_str().unwrap()]);
    assert_eq!(lines.len(), 210);
    assert!(lines.iter().all(|l| l["certified"] == false));
    // A graph of 210 references finds the base's exact top 50, and the base's range estimated
    // from the map's range sample normalises nearly as its whole row does: most top-1s are the
    // exact shortlist's and Recall@1 is close to its (normalised over the shortlist alone, the
    // base's weight doubled and Recall@1 fell by two thirds).
    let same = lines
        .iter()
        .zip(&exact_lines)
        .filter(|(a, e)| a["top"][0]["ref_idx"] == e["top"][0]["ref_idx"])
        .count();
    assert!(
        same >= 168 && (recall - exact_recall).abs() <= 0.03,
        "{same} of 210 top-1s are the exact shortlist's; Recall@1 {recall} against {exact_recall}"
    );
    let record = tmp.path().join("base.usearch.json");
    let text = fs::read_to_string(&record).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["fingerprint"] = serde_json::json!({"kind": "another"});
    fs::write(&record, json.to_string()).unwrap();
    let out = localize(
        &[
            "--own-queries",
            "--fusion",
            "shortlist:50",
            "--ann",
            ann.to_str().unwrap(),
        ],
        "",
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("built for another technique"),
        "{stderr}"
    );
    // An index needs shortlist fusion.
    let out = localize(&["--own-queries", "--ann", ann.to_str().unwrap()], "");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("needs shortlist fusion"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Streamed paths: an undecodable one is reported on its line and the next still runs.
    let queries = data_root.join("essex3in1-thumbs/query");
    let bad = tmp.path().join("not-an-image.png");
    fs::write(&bad, b"no image here").unwrap();
    let stream = format!(
        "{}\n{}\n",
        bad.display(),
        queries.join("0000003.png").display()
    );
    let out = localize(&["-"], &stream);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("1 of 2 queries failed"), "{stderr}");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(
        lines[0]["error"]
            .as_str()
            .unwrap()
            .contains("not-an-image.png"),
        "{}",
        lines[0]
    );
    assert_eq!(lines[1]["top"].as_array().unwrap().len(), 5);
    assert!(lines[1]["chosen"].is_string());

    let out = localize(&["-"], "");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no queries"));

    // Ground truth that does not fit the queries scored is an error, never a wrong Recall@1:
    // one row for two query paths, and a streamed query past the file's last row.
    let gt = tmp.path().join("one-row.csv");
    fs::write(&gt, "query,refs\n0,3\n").unwrap();
    let (q3, q4) = (queries.join("0000003.png"), queries.join("0000004.png"));
    let two = [
        "--ground-truth",
        gt.to_str().unwrap(),
        q3.to_str().unwrap(),
        q4.to_str().unwrap(),
    ];
    let out = localize(&two, "");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("--ground-truth does not fit 2 queries against 210 references")
            && stderr.contains("one-row.csv: ground truth has 1 rows"),
        "{stderr}"
    );
    let streamed = format!("{}\n{}\n", q3.display(), q4.display());
    let out = localize(&["--ground-truth", gt.to_str().unwrap(), "-"], &streamed);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("query 1 (") && stderr.contains("has no row in the ground truth"),
        "{stderr}"
    );
    let out = localize(&["--experiment", "default", "--own-queries"], "");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("was built for experiment `small`, not `default`"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
