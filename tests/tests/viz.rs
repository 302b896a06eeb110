//! `vpr viz` run as the real binary on the shared data: a match gallery rendered in headless
//! Chromium (every image it lists must load), precision–recall curves and a similarity map.

use std::path::{Path, PathBuf};
use std::process::Command;

use vpr_tests::{fails, run_vpr, shared_dir};

/// VPR-Bench's NetVLAD and HOG matrices on SPEDTEST, imported into `dir`.
fn spedtest_matrices(shared: &Path, dir: &Path) -> [PathBuf; 2] {
    let pre = shared.join("vpr-bench/precomputed_matches/SPEDTEST");
    ["NetVLAD", "HOG"].map(|t| {
        let out = dir.join(format!("{t}.npy"));
        let input = pre.join(t).join("precomputed_data_corrected.npy");
        run_vpr(
            &[
                "import",
                "vpr-bench",
                input.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            dir,
        );
        out
    })
}

/// Headless Chromium, bounded in time; `None` (after saying so) outside CI when it is missing,
/// a panic under CI (`cargo xtask setup` installs it).
fn chromium() -> Option<&'static str> {
    let found = Command::new("chromium")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if found {
        return Some("chromium");
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "chromium is missing: `cargo xtask setup` installs it"
    );
    eprintln!("not run: chromium is missing");
    None
}

/// Runs headless Chromium on `page` with `args`, killed after 120 s; its stdout.
fn run_chromium(browser: &str, args: &[&str], page: &Path) -> String {
    let url = format!("file://{}", page.display());
    let out = Command::new("timeout")
        .args([
            "120",
            browser,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
        ])
        .args(args)
        .arg(&url)
        .output()
        .expect("timeout and chromium run");
    assert!(
        out.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn gallery_pages_frame_matches_and_chromium_loads_every_image() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let [netvlad, hog] = spedtest_matrices(&shared, tmp.path());
    let dataset = shared.join("datasets/sped-thumbs");
    let out = tmp.path().join("gallery");
    let (ds, out_s) = (dataset.to_str().unwrap(), out.to_str().unwrap());
    let fused = format!("netvlad+hog={},{}", netvlad.display(), hog.display());
    let args = [
        "viz",
        "matches",
        "--dataset",
        ds,
        "--similarity",
        netvlad.to_str().unwrap(),
        "--panel",
        &fused,
        "--out",
        out_s,
        "--k",
        "3",
        "--only-wrong",
        "--limit",
        "10",
    ];
    run_vpr(&args, tmp.path());
    let pages: Vec<PathBuf> = {
        let mut p: Vec<PathBuf> = std::fs::read_dir(out.join("pages"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        p.sort();
        p
    };
    assert_eq!(pages.len(), 10);
    // NetVLAD is wrong at top-1 on every page shown: its first reference is framed in the
    // wrong colour, the query in the query colour (tiles start at x = 170, y = 44, 212 apart).
    let page = image::open(&pages[0]).unwrap().to_rgb8();
    assert_eq!(page.width(), 170 + 5 * 212 + 12);
    assert_eq!(page.get_pixel(170 + 1, 44 + 1).0, [0, 114, 178]);
    assert_eq!(page.get_pixel(170 + 212 + 1, 44 + 1).0, [213, 94, 0]);
    // The first page is query 0 only if NetVLAD gets it wrong: the names follow the selection.
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    for p in &pages {
        let name = p.file_name().unwrap().to_str().unwrap();
        assert!(
            html.contains(&format!("thumbs/{name}")),
            "{name} not listed"
        );
        assert!(out.join("thumbs").join(name).is_file());
    }
    // Rewriting its own gallery is fine; a folder it did not write is refused.
    run_vpr(&args, tmp.path());
    let other = tmp.path().join("notes");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("mine.txt"), "keep").unwrap();
    let mut refused = args;
    refused[9] = other.to_str().unwrap();
    let e = fails(&refused, tmp.path());
    assert!(e.contains("exists and is not a gallery vpr wrote"), "{e}");
    let e = fails(
        &[
            "viz",
            "matches",
            "--dataset",
            ds,
            "--similarity",
            netvlad.to_str().unwrap(),
            "--out",
            tmp.path().join("g2").to_str().unwrap(),
            "--queries",
            "3,700",
        ],
        tmp.path(),
    );
    assert!(
        e.contains("--queries `3,700`: query 700 is out of range (there are 607)"),
        "{e}"
    );

    let Some(browser) = chromium() else { return };
    let index = out.join("index.html");
    let dom = run_chromium(
        browser,
        &["--virtual-time-budget=10000", "--dump-dom"],
        &index,
    );
    assert!(dom.contains("data-images=\"10\""), "{dom}");
    assert!(
        dom.contains("data-loaded=\"10\""),
        "not every image loaded: {dom}"
    );
    let shot = tmp.path().join("shot.png");
    run_chromium(
        browser,
        &[
            "--hide-scrollbars",
            "--window-size=1280,900",
            &format!("--screenshot={}", shot.display()),
        ],
        &index,
    );
    let shot = image::open(&shot).unwrap().to_rgb8();
    assert_eq!(shot.dimensions(), (1280, 900));
    // Thumbnails drawn, not a blank page: the frames' colours are on the screen.
    let has = |c: [u8; 3]| shot.pixels().any(|p| p.0 == c);
    assert!(
        has([213, 94, 0]) || has([0, 158, 115]),
        "no frame colour in the screenshot"
    );
}

#[test]
fn a_gallery_names_an_image_it_cannot_read() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("corridor");
    for side in ["query", "ref"] {
        std::fs::create_dir_all(root.join(side)).unwrap();
        for i in 0..3 {
            let name = format!("{i:07}.jpg");
            let src = shared.join("datasets/corridor").join(side).join(&name);
            std::fs::copy(src, root.join(side).join(&name)).unwrap();
        }
    }
    let gt = vpr_data::GroundTruth::from_rows("gt", vec![vec![0], vec![1], vec![2]]);
    gt.write_csv(&root.join("ground_truth.csv")).unwrap();
    let broken = root.join("ref/0000001.jpg");
    std::fs::write(&broken, b"not a jpeg").unwrap();
    let s = tmp.path().join("s.npy");
    vpr_data::npy::write_array(&s, &ndarray::Array2::<f32>::eye(3)).unwrap();
    let e = fails(
        &[
            "viz",
            "matches",
            "--dataset",
            root.to_str().unwrap(),
            "--similarity",
            s.to_str().unwrap(),
            "--out",
            tmp.path().join("g").to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(e.contains(&format!("{}", broken.display())), "{e}");
    // A matrix of another shape is refused naming it.
    let wrong = tmp.path().join("wrong.npy");
    vpr_data::npy::write_array(&wrong, &ndarray::Array2::<f32>::eye(4)).unwrap();
    let e = fails(
        &[
            "viz",
            "matrix",
            "--dataset",
            root.to_str().unwrap(),
            "--similarity",
            wrong.to_str().unwrap(),
            "--out",
            tmp.path().join("m").to_str().unwrap(),
        ],
        tmp.path(),
    );
    assert!(e.contains(&format!("{}", wrong.display())), "{e}");
}

#[test]
fn pr_curves_and_similarity_map_from_the_shared_data() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let [netvlad, hog] = spedtest_matrices(&shared, tmp.path());
    let sped = shared.join("datasets/sped-thumbs");
    let stem = tmp.path().join("pr");
    let fused = format!("netvlad+hog={},{}", netvlad.display(), hog.display());
    run_vpr(
        &[
            "viz",
            "pr",
            "--dataset",
            sped.to_str().unwrap(),
            "--similarity",
            netvlad.to_str().unwrap(),
            "--similarity",
            hog.to_str().unwrap(),
            "--curve",
            &fused,
            "--out",
            stem.to_str().unwrap(),
        ],
        tmp.path(),
    );
    let png = image::open(tmp.path().join("pr.png")).unwrap();
    assert_eq!((png.width(), png.height()), (1200, 700));
    let svg = std::fs::read_to_string(tmp.path().join("pr.svg")).unwrap();
    // NetVLAD's AUC-PR on SPEDTEST as VPR-Bench computes it is 0.818457.
    assert!(svg.contains("NetVLAD (AUC 0.818)"), "legend");
    assert!(svg.contains("netvlad+hog (AUC "), "legend");

    // The gardens-point thumbnails are a route: SAD's map, a window of it.
    let gardens = shared.join("datasets/gardens-point-thumbs");
    let sad = tmp.path().join("sad.npy");
    run_vpr(
        &[
            "similarity",
            "--dataset",
            gardens.to_str().unwrap(),
            "--technique",
            "sad",
            "--out",
            sad.to_str().unwrap(),
            "--allow-gaps",
        ],
        tmp.path(),
    );
    let map = tmp.path().join("map");
    run_vpr(
        &[
            "viz",
            "matrix",
            "--dataset",
            gardens.to_str().unwrap(),
            "--similarity",
            sad.to_str().unwrap(),
            "--queries",
            "20-79",
            "--out",
            map.to_str().unwrap(),
            "--allow-gaps",
        ],
        tmp.path(),
    );
    let png = image::open(tmp.path().join("map.png")).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), (900, 890));
    assert!(
        png.pixels().any(|p| p.0 == [255, 0, 0]),
        "the ground truth is outlined in red"
    );
    let svg = std::fs::read_to_string(tmp.path().join("map.svg")).unwrap();
    assert!(svg.contains("sad on gardens-point-thumbs, queries 20-79"));
    // 60 queries × 200 references: one cell per query, two references per cell.
    assert!(
        svg.contains("60 queries × 200 references, 1×2 per cell"),
        "note"
    );
}
