//! Datasets in VPR-Bench's layout: `DIR/query/*`, `DIR/ref/*` and `DIR/ground_truth_new.npy`.
//!
//! Images are ordered by the integer in their file name (`2.png` before `10.png`), listed when
//! the dataset is opened and decoded only when asked for.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};

use image::DynamicImage;
use rayon::prelude::*;
use sha2::{Digest, Sha256};

use crate::ground_truth::{BindReport, GroundTruth};
use crate::{DataError, Result};

/// File extensions accepted as images.
pub const IMAGE_EXTENSIONS: &[&str] = &[
    "png", "jpg", "jpeg", "bmp", "tif", "tiff", "ppm", "pgm", "pnm", "webp",
];

/// The ground-truth file names looked for, in order.
pub const GROUND_TRUTH_FILES: &[&str] = &["ground_truth_new.npy", "ground_truth.csv"];

/// A dataset on disk: its image lists and its ground truth, fitted to its size.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    name: String,
    queries: Vec<PathBuf>,
    refs: Vec<PathBuf>,
    ground_truth: GroundTruth,
    bind_report: BindReport,
}

/// The sizes of a dataset's images, found by decoding every one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageStats {
    /// Smallest (width, height) seen, each dimension on its own.
    pub min: (u32, u32),
    /// Largest (width, height) seen, each dimension on its own.
    pub max: (u32, u32),
}

impl Dataset {
    /// Opens the dataset in `root`: lists its images and reads and fits its ground truth.
    pub fn open(root: &Path) -> Result<Self> {
        if !root.is_dir() {
            return Err(DataError::io(
                root,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such dataset folder"),
            ));
        }
        let queries = list_images(&root.join("query"), "query")?;
        let refs = list_images(&root.join("ref"), "ref")?;
        let gt_path = GROUND_TRUTH_FILES
            .iter()
            .map(|f| root.join(f))
            .find(|p| p.is_file())
            .ok_or_else(|| DataError::MissingGroundTruth {
                path: root.join(GROUND_TRUTH_FILES[0]),
            })?;
        let (ground_truth, bind_report) =
            GroundTruth::read(&gt_path)?.bind(queries.len(), refs.len())?;
        let name = root.file_name().map_or_else(
            || root.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        Ok(Dataset {
            root: root.to_owned(),
            name,
            queries,
            refs,
            ground_truth,
            bind_report,
        })
    }

    /// The dataset's folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The dataset's name (its folder's name).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of queries.
    pub fn n_queries(&self) -> usize {
        self.queries.len()
    }

    /// Number of references.
    pub fn n_refs(&self) -> usize {
        self.refs.len()
    }

    /// Query image paths, in order.
    pub fn queries(&self) -> &[PathBuf] {
        &self.queries
    }

    /// Reference image paths, in order.
    pub fn refs(&self) -> &[PathBuf] {
        &self.refs
    }

    /// The ground truth, fitted to this dataset.
    pub fn ground_truth(&self) -> &GroundTruth {
        &self.ground_truth
    }

    /// What fitting the ground truth had to drop.
    pub fn bind_report(&self) -> BindReport {
        self.bind_report
    }

    /// Decodes query `i`.
    pub fn load_query(&self, i: usize) -> Result<DynamicImage> {
        load_image(&self.queries[i])
    }

    /// Decodes reference `i`.
    pub fn load_ref(&self, i: usize) -> Result<DynamicImage> {
        load_image(&self.refs[i])
    }

    /// Decodes every image in parallel, calling `tick` after each, and reports their sizes.
    pub fn verify_images(&self, tick: &(dyn Fn() + Sync)) -> Result<ImageStats> {
        let sizes = self
            .queries
            .par_iter()
            .chain(self.refs.par_iter())
            .map(|p| {
                let img = load_image(p);
                tick();
                img.map(|i| (i.width(), i.height()))
            })
            .collect::<Result<Vec<_>>>()?;
        let fold = |f: fn(u32, u32) -> u32, init: u32| {
            sizes
                .iter()
                .fold((init, init), |(w, h), &(iw, ih)| (f(w, iw), f(h, ih)))
        };
        Ok(ImageStats {
            min: fold(u32::min, u32::MAX),
            max: fold(u32::max, 0),
        })
    }

    /// Checks that a `rows`×`cols` similarity matrix read from `path` fits this dataset.
    pub fn check_matrix(&self, path: &Path, rows: usize, cols: usize) -> Result<()> {
        if rows != self.n_queries() || cols != self.n_refs() {
            return Err(DataError::MatrixDoesNotFit {
                path: path.to_owned(),
                rows,
                cols,
                n_queries: self.n_queries(),
                n_refs: self.n_refs(),
            });
        }
        Ok(())
    }
}

/// Decodes one image file.
pub fn load_image(path: &Path) -> Result<DynamicImage> {
    let reader = image::ImageReader::open(path)
        .map_err(|e| DataError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| DataError::io(path, e))?;
    reader.decode().map_err(|error| DataError::Image {
        path: path.to_owned(),
        error,
    })
}

/// Lists the images of one folder, ordered by the integer in each file name.
///
/// Hidden files (names starting with `.`) are passed over; any other file that is not an image
/// by its extension is an error, since a stray file would shift every later index.
pub fn list_images(dir: &Path, what: &'static str) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        let root = dir.parent().unwrap_or(dir);
        return Err(DataError::MissingFolder {
            path: root.to_owned(),
            what,
        });
    }
    let mut indexed = Vec::new();
    for entry in fs::read_dir(dir).map_err(|e| DataError::io(dir, e))? {
        let entry = entry.map_err(|e| DataError::io(dir, e))?;
        let path = entry.path();
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') {
            continue;
        }
        let is_image = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()));
        if !is_image || !path.is_file() {
            return Err(DataError::NotAnImage {
                path,
                expected: "png, jpg, bmp, tif, ppm, webp",
            });
        }
        let index =
            index_in_name(&path).ok_or_else(|| DataError::NoIndexInName { path: path.clone() })?;
        indexed.push((index, path));
    }
    if indexed.is_empty() {
        return Err(DataError::EmptyFolder {
            path: dir.to_owned(),
        });
    }
    indexed.sort();
    if let Some(w) = indexed.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(DataError::DuplicateIndex {
            path: w[1].1.clone(),
            other: w[0].1.clone(),
            index: w[0].0,
        });
    }
    Ok(indexed.into_iter().map(|(_, p)| p).collect())
}

/// The last run of digits in a file's stem: `Image012.jpg` → 12.
fn index_in_name(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_str()?;
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end]
        .rfind(|c: char| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// The content checksum of a folder: sha256 over the sorted list of
/// `relative/path<TAB>sha256-of-file<LF>` lines of every file below it (hidden files included,
/// so that nothing can change unseen).
pub fn content_checksum(root: &Path) -> Result<String> {
    let mut files = Vec::new();
    for entry in walkdir::WalkDir::new(root).follow_links(true) {
        let entry = entry.map_err(|e| {
            let path = e.path().unwrap_or(root).to_owned();
            DataError::io(path, e.into())
        })?;
        if entry.file_type().is_file() {
            let rel = entry.path().strip_prefix(root).unwrap_or(entry.path());
            let rel = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy())
                .collect::<Vec<_>>();
            files.push((rel.join("/"), entry.into_path()));
        }
    }
    files.sort();
    let hashes = files
        .par_iter()
        .map(|(rel, path)| Ok(format!("{rel}\t{}\n", file_sha256(path)?)))
        .collect::<Result<Vec<_>>>()?;
    let mut total = Sha256::new();
    for line in hashes {
        total.update(line.as_bytes());
    }
    Ok(hex::encode(total.finalize()))
}

/// The sha256 of one file, as lower-case hex.
pub fn file_sha256(path: &Path) -> Result<String> {
    let mut file = fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = file.read(&mut buf).map_err(|e| DataError::io(path, e))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex::encode(hasher.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_is_the_last_digit_run() {
        assert_eq!(index_in_name(Path::new("0000012.png")), Some(12));
        assert_eq!(index_in_name(Path::new("img_3_cam07.jpg")), Some(7));
        assert_eq!(index_in_name(Path::new("frame.jpg")), None);
    }

    #[test]
    fn images_order_by_integer_not_lexically() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["10.png", "2.png", "1.png"] {
            fs::write(dir.path().join(name), b"").unwrap();
        }
        fs::write(dir.path().join(".DS_Store"), b"").unwrap();
        let names: Vec<_> = list_images(dir.path(), "query")
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["1.png", "2.png", "10.png"]);
        fs::write(dir.path().join("02.png"), b"").unwrap();
        let msg = list_images(dir.path(), "query").unwrap_err().to_string();
        assert!(msg.contains("index 2 is also used by"), "{msg}");
    }

    #[test]
    fn checksum_changes_with_content_and_name() {
        let dir = tempfile::tempdir().unwrap();
        fs::create_dir(dir.path().join("query")).unwrap();
        fs::write(dir.path().join("query/0.png"), b"a").unwrap();
        let a = content_checksum(dir.path()).unwrap();
        // sha256("query/0.png\t" + sha256("a") + "\n"), computed with Python's hashlib.
        assert_eq!(
            a,
            "5ca40ff2503135203b2346776f1f86137896fa7379bda1a1e383bd17b7461937"
        );
        fs::write(dir.path().join("query/0.png"), b"b").unwrap();
        assert_ne!(content_checksum(dir.path()).unwrap(), a);
    }
}
