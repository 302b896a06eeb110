//! Fetching datasets: from a mirror folder, and by download from an HTTP server on 127.0.0.1
//! started inside the test; a dataset appears under the data root only whole and verified.

use std::fs;
use std::io::Write;
use std::path::Path;
use std::thread;

use vpr_data::content_checksum;
use vpr_project::fetch::{FetchOutcome, FetchPlan, From};
use vpr_project::{DatasetEntry, Manifests};

/// Writes a 2x2 grey PNG whose pixels are all `level`.
fn png(path: &Path, level: u8) {
    image::GrayImage::from_pixel(2, 2, image::Luma([level]))
        .save(path)
        .unwrap();
}

/// A small dataset folder in VPR-Bench's layout.
fn make_dataset(dir: &Path) {
    for (s, sub) in ["query", "ref"].iter().enumerate() {
        fs::create_dir_all(dir.join(sub)).unwrap();
        for i in 0..2 {
            png(&dir.join(sub).join(format!("{i}.png")), (10 * s + i) as u8);
        }
    }
    fs::write(dir.join("ground_truth.csv"), "query,refs\n0,0\n1,1\n").unwrap();
}

/// No manifests beyond the entry under test: recipes play no part here.
fn no_manifests() -> Manifests {
    Manifests::from_entries(Path::new("data-manifests"), Vec::new(), Vec::new()).unwrap()
}

/// Fetches `e` into `root` from `mirror` (or a URL), as `vpr data fetch` does by default.
fn fetch(
    e: &DatasetEntry,
    root: &Path,
    mirror: Option<&Path>,
) -> vpr_project::Result<FetchOutcome> {
    let manifests = no_manifests();
    let plan = FetchPlan {
        manifests: &manifests,
        mirror,
        upstream: None,
        from: From::Any,
        progress: &|_, _| {},
    };
    vpr_project::fetch::fetch(e, root, &plan)
}

fn entry(checksum: String, url: Option<String>) -> DatasetEntry {
    DatasetEntry {
        name: "mini".into(),
        folder: "mini".into(),
        description: String::new(),
        provenance: String::new(),
        licence: String::new(),
        condition: String::new(),
        sequential: false,
        n_queries: Some(2),
        n_refs: Some(2),
        source: Default::default(),
        checksum: Some(checksum),
        obtain: None,
        url,
        recipe: None,
        allow_gaps: false,
    }
}

/// Zips the files of `dir` under the folder name `prefix/`.
fn zip_folder(dir: &Path, prefix: &str) -> Vec<u8> {
    let mut out = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options = zip::write::SimpleFileOptions::default();
    for e in walk(dir) {
        let rel = e
            .strip_prefix(dir)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        out.start_file(format!("{prefix}{rel}"), options).unwrap();
        out.write_all(&fs::read(&e).unwrap()).unwrap();
    }
    out.finish().unwrap().into_inner()
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut files = Vec::new();
    for e in fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            files.extend(walk(&p))
        } else {
            files.push(p)
        }
    }
    files.sort();
    files
}

/// Serves `body` at `/mini.zip` (404 elsewhere) for `requests` requests on 127.0.0.1.
fn serve(body: Vec<u8>, requests: usize) -> (String, thread::JoinHandle<()>) {
    let server = tiny_http::Server::http("127.0.0.1:0").unwrap();
    let addr = server.server_addr().to_ip().unwrap();
    let handle = thread::spawn(move || {
        for request in server.incoming_requests().take(requests) {
            let response = if request.url() == "/mini.zip" {
                tiny_http::Response::from_data(body.clone())
            } else {
                tiny_http::Response::from_data(Vec::new()).with_status_code(404)
            };
            request.respond(response).unwrap();
        }
    });
    (format!("http://{addr}"), handle)
}

/// Names under the data root, hidden temp folders included.
fn names(root: &Path) -> Vec<String> {
    let mut n: Vec<String> = fs::read_dir(root)
        .map(|d| {
            d.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    n.sort();
    n
}

#[test]
fn copies_from_mirror_then_finds_it_present() {
    let tmp = tempfile::tempdir().unwrap();
    let mirror = tmp.path().join("mirror");
    make_dataset(&mirror.join("mini"));
    let e = entry(content_checksum(&mirror.join("mini")).unwrap(), None);
    let root = tmp.path().join("data");
    let outcome = fetch(&e, &root, Some(&mirror)).unwrap();
    assert_eq!(outcome, FetchOutcome::FromMirror(mirror.join("mini")));
    assert_eq!(
        Some(content_checksum(&root.join("mini")).unwrap()),
        e.checksum
    );
    assert_eq!(fetch(&e, &root, None).unwrap(), FetchOutcome::Present);
    assert_eq!(names(&root), ["mini"]);
}

#[test]
fn downloads_a_zip_over_http_and_verifies_it() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    make_dataset(&src);
    let checksum = content_checksum(&src).unwrap();
    let (base, server) = serve(zip_folder(&src, "mini/"), 1);
    let e = entry(checksum.clone(), Some(format!("{base}/mini.zip")));
    let root = tmp.path().join("data");
    let outcome = fetch(&e, &root, None).unwrap();
    assert_eq!(
        outcome,
        FetchOutcome::Downloaded(format!("{base}/mini.zip"))
    );
    assert_eq!(content_checksum(&root.join("mini")).unwrap(), checksum);
    assert_eq!(names(&root), ["mini"], "no temp folder left behind");
    server.join().unwrap();
}

#[test]
fn bad_downloads_leave_nothing_under_the_data_root() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    make_dataset(&src);
    let checksum = content_checksum(&src).unwrap();
    // The archive holds the dataset's files directly (no folder), but one file differs.
    png(&src.join("ref/1.png"), 99);
    let (base, server) = serve(zip_folder(&src, ""), 3);
    let root = tmp.path().join("data");

    let e = entry(checksum.clone(), Some(format!("{base}/mini.zip")));
    let msg = fetch(&e, &root, None).unwrap_err().to_string();
    assert!(msg.starts_with("dataset `mini` at "), "{msg}");
    assert!(
        msg.contains(&format!("does not match the manifest's {checksum}")),
        "{msg}"
    );
    assert!(names(&root).is_empty(), "{:?}", names(&root));

    let e = entry(checksum.clone(), Some(format!("{base}/missing.zip")));
    let msg = fetch(&e, &root, None).unwrap_err().to_string();
    assert!(msg.contains("download of") && msg.contains("404"), "{msg}");
    assert!(names(&root).is_empty());

    // A dataset neither in a mirror nor with a URL says so.
    let e = entry(checksum, None);
    let msg = fetch(&e, &root, None).unwrap_err().to_string();
    assert!(
        msg.contains(
            "not in the mirror (VPR_DATA_MIRROR is not set) and the manifest names no recipe or url"
        ),
        "{msg}"
    );
    drop(server);
}

#[test]
fn an_existing_folder_that_differs_is_never_overwritten() {
    let tmp = tempfile::tempdir().unwrap();
    let mirror = tmp.path().join("mirror");
    make_dataset(&mirror.join("mini"));
    let e = entry(content_checksum(&mirror.join("mini")).unwrap(), None);
    let root = tmp.path().join("data");
    make_dataset(&root.join("mini"));
    png(&root.join("mini/query/0.png"), 200);
    let before = fs::read(root.join("mini/query/0.png")).unwrap();
    let msg = fetch(&e, &root, Some(&mirror)).unwrap_err().to_string();
    assert!(msg.contains("content checksum"), "{msg}");
    assert_eq!(fs::read(root.join("mini/query/0.png")).unwrap(), before);
}

#[test]
fn a_user_supplied_dataset_names_its_folder_and_where_to_get_it() {
    let tmp = tempfile::tempdir().unwrap();
    let (root, mirror) = (tmp.path().join("data"), tmp.path().join("mirror"));
    let e = DatasetEntry {
        source: vpr_project::DatasetSource::User,
        checksum: None,
        obtain: Some("get it from the lab and put it there".into()),
        n_queries: None,
        n_refs: None,
        ..entry(String::new(), None)
    };
    let err = fetch(&e, &root, Some(&mirror)).unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "dataset `mini` is not at {} and has no mirror or download here: get it from the lab and put it there",
            root.join("mini").display()
        )
    );
    assert!(!root.join("mini").exists());
    // A mirror that happens to hold it supplies it; there is no checksum to verify.
    make_dataset(&mirror.join("mini"));
    assert_eq!(
        fetch(&e, &root, Some(&mirror)).unwrap(),
        FetchOutcome::FromMirror(mirror.join("mini"))
    );
    assert_eq!(
        fetch(&e, &root, None).unwrap(),
        FetchOutcome::PresentUnpinned
    );
    assert_eq!(
        content_checksum(&root.join("mini")).unwrap(),
        content_checksum(&mirror.join("mini")).unwrap()
    );
}
