//! Datasets in VPR-Bench's layout: `DIR/query/*`, `DIR/ref/*` and `DIR/ground_truth_new.npy`
//! (VPR-methods-evaluation's `DIR/queries/*` and `DIR/database/*` are read the same way).
//!
//! Images are ordered by the integer in their file name (`2.png` before `10.png`), or by file
//! name where every name starts with UTM coordinates (`@EAST@NORTH@…`, VPR-methods-evaluation's
//! convention), listed when the dataset is opened and decoded only when asked for.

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

/// Whether a dataset may skip numbers in its image names and name references past its last one.
///
/// Images are indexed by their position in integer order, so a missing file (`ref/0000050.jpg`
/// deleted) silently shifts every later reference against the ground truth. By default a gap in
/// the numbering, or a ground-truth reference past the last one, is therefore an error;
/// [`Gaps::Allow`] is for datasets numbered that way on purpose (VPR-Bench's Gardens Point
/// ground truth names references 200 and 201 of 200, the ends of tolerance windows), and drops
/// such references from their rows, as VPR-Bench's evaluation ignores them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Gaps {
    /// A gap or a reference past the last one is an error.
    #[default]
    Refuse,
    /// Gaps are accepted and references past the last one dropped.
    Allow,
}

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

impl ImageStats {
    /// The smallest and largest of `(width, height)` sizes, each dimension on its own.
    fn of(sizes: &[(u32, u32)]) -> Self {
        let fold = |f: fn(u32, u32) -> u32, init: u32| {
            sizes
                .iter()
                .fold((init, init), |(w, h), &(iw, ih)| (f(w, iw), f(h, ih)))
        };
        ImageStats {
            min: fold(u32::min, u32::MAX),
            max: fold(u32::max, 0),
        }
    }
}

impl Dataset {
    /// Opens the dataset in `root`: lists its images and reads and fits its ground truth; a gap
    /// in the numbering or a reference past the last one is an error (see [`Gaps`]).
    pub fn open(root: &Path) -> Result<Self> {
        Self::open_with(root, Gaps::Refuse)
    }

    /// [`Dataset::open`], with gaps refused or allowed.
    pub fn open_with(root: &Path, gaps: Gaps) -> Result<Self> {
        if root.exists() && !root.is_dir() {
            return Err(DataError::NotAFolder {
                path: root.to_owned(),
                what: "dataset",
            });
        }
        if !root.is_dir() {
            return Err(DataError::io(
                root,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such dataset folder"),
            ));
        }
        let mut sides = Vec::new();
        for (what, dir) in [("query", query_dir(root)), ("ref", ref_dir(root))] {
            let indexed = list_indexed(&dir, what)?;
            if gaps == Gaps::Refuse
                && let Some(w) = indexed.windows(2).find(|w| w[1].0 != w[0].0 + 1)
            {
                return Err(DataError::NumberingGap {
                    path: w[1].1.clone(),
                    before: w[0].1.clone(),
                    missing: w[0].0 + 1,
                });
            }
            sides.push(indexed.into_iter().map(|(_, p)| p).collect::<Vec<_>>());
        }
        let refs = sides.pop().unwrap_or_default();
        let queries = sides.pop().unwrap_or_default();
        let (ground_truth, bind_report) =
            GroundTruth::read(&ground_truth_path(root)?)?.bind(queries.len(), refs.len(), gaps)?;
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
        Ok(ImageStats::of(&sizes))
    }

    /// Decodes every image once, in parallel, calling `tick` after each: the dataset's
    /// [`content_checksum`] (the value that function gives for its folder) and its image sizes,
    /// for a check that wants both without decoding twice.
    pub fn checksum_and_stats(&self, tick: &(dyn Fn() + Sync)) -> Result<(String, ImageStats)> {
        let ground_truth = GroundTruth::read(&ground_truth_path(&self.root)?)?;
        let (text, sizes) = content_text(&self.queries, &self.refs, &ground_truth, tick)?;
        Ok((sha256_hex(text.as_bytes()), ImageStats::of(&sizes)))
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

/// The ground-truth file of the dataset in `root`: the first of [`GROUND_TRUTH_FILES`] there.
pub fn ground_truth_path(root: &Path) -> Result<PathBuf> {
    GROUND_TRUTH_FILES
        .iter()
        .map(|f| root.join(f))
        .find(|p| p.is_file())
        .ok_or_else(|| DataError::MissingGroundTruth {
            path: root.join(GROUND_TRUTH_FILES[0]),
        })
}

/// The largest image file read, the `image` crate's default decoding limit (512 MiB): a larger
/// one is refused before it is read.
pub const MAX_IMAGE_FILE: u64 = 512 << 20;

/// Decodes one image file: JPEG (recognised by its first bytes, whatever the extension) with
/// libjpeg-turbo (see [`crate::jpeg`]), every other format with the `image` crate, both within
/// the `image` crate's default memory limit. Only a regular file of at most [`MAX_IMAGE_FILE`]
/// bytes is read, so a device or a FIFO given as an image (`/dev/zero`) is an error, not an
/// endless read.
pub fn load_image(path: &Path) -> Result<DynamicImage> {
    let bytes = read_bounded(path, MAX_IMAGE_FILE, "an image")?;
    if crate::jpeg::is_jpeg(&bytes) {
        return crate::jpeg::decode(path, &bytes);
    }
    image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| DataError::io(path, e))?
        .decode()
        .map_err(|error| DataError::Image {
            path: path.to_owned(),
            error,
        })
}

/// The bytes of the regular file `path`, of at most `max` bytes (`what` it should be, such as
/// `an image`, names it in errors): a device or a FIFO (`/dev/zero`), a larger or an empty file
/// is an error, not an endless read or an allocation of what the file claims.
pub fn read_bounded(path: &Path, max: u64, what: &str) -> Result<Vec<u8>> {
    let refuse = |kind: std::io::ErrorKind, reason: String| {
        DataError::io(path, std::io::Error::new(kind, reason))
    };
    let file = fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let meta = file.metadata().map_err(|e| DataError::io(path, e))?;
    if !meta.is_file() {
        let reason = format!("not a regular file, not {what}");
        return Err(refuse(std::io::ErrorKind::InvalidInput, reason));
    }
    if meta.len() > max {
        let reason = format!("{} bytes, more than the {max} {what} may have", meta.len());
        return Err(refuse(std::io::ErrorKind::InvalidInput, reason));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    // Bounded even if the file grows while it is read.
    file.take(max)
        .read_to_end(&mut bytes)
        .map_err(|e| DataError::io(path, e))?;
    if bytes.is_empty() {
        let reason = format!("empty file, not {what}");
        return Err(refuse(std::io::ErrorKind::InvalidData, reason));
    }
    Ok(bytes)
}

/// The queries' folder of a dataset: `query` (VPR-Bench), else `queries` where only that exists
/// (VPR-methods-evaluation's layout).
pub fn query_dir(root: &Path) -> PathBuf {
    side_dir(root, "query", "queries")
}

/// The references' folder of a dataset: `ref` (VPR-Bench), else `database` where only that
/// exists (VPR-methods-evaluation's layout).
pub fn ref_dir(root: &Path) -> PathBuf {
    side_dir(root, "ref", "database")
}

/// `root/name`, or `root/alias` when only the alias exists.
fn side_dir(root: &Path, name: &str, alias: &str) -> PathBuf {
    let (dir, other) = (root.join(name), root.join(alias));
    if !dir.exists() && other.is_dir() {
        other
    } else {
        dir
    }
}

/// Lists the images of one folder, ordered by the integer in each file name, or by file name
/// when every name starts with UTM coordinates (`@EAST@NORTH@…`).
///
/// Hidden files (names starting with `.`) are passed over; any other file that is not an image
/// by its extension is an error, since a stray file would shift every later index.
pub fn list_images(dir: &Path, what: &'static str) -> Result<Vec<PathBuf>> {
    Ok(list_indexed(dir, what)?
        .into_iter()
        .map(|(_, p)| p)
        .collect())
}

/// [`list_images`] with each file's index.
fn list_indexed(dir: &Path, what: &'static str) -> Result<Vec<(u64, PathBuf)>> {
    let mut images = list_files(dir, what)?;
    // Images named by their UTM coordinates (VPR-methods-evaluation's `@EAST@NORTH@…`) carry
    // no frame number; such folders are ordered by file name, as that toolkit sorts them.
    if images.iter().all(|p| utm_name(p).is_some()) {
        images.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
        return Ok((0..).zip(images).collect());
    }
    let mut indexed = Vec::with_capacity(images.len());
    for path in images {
        let index =
            index_in_name(&path).ok_or_else(|| DataError::NoIndexInName { path: path.clone() })?;
        indexed.push((index, path));
    }
    indexed.sort();
    if let Some(w) = indexed.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(DataError::DuplicateIndex {
            path: w[1].1.clone(),
            other: w[0].1.clone(),
            index: w[0].0,
        });
    }
    Ok(indexed)
}

/// The UTM coordinates at the start of a path's file name, if any.
fn utm_name(path: &Path) -> Option<[f64; 2]> {
    path.file_name()
        .and_then(|n| n.to_str())
        .and_then(crate::positions::utm_of_name)
}

/// Lists the images of a folder whose every file name starts with UTM coordinates, ordered by
/// file name; the first (in name order) that does not is an error naming it.
pub fn list_utm_images(dir: &Path, what: &'static str) -> Result<Vec<PathBuf>> {
    let mut images = list_files(dir, what)?;
    images.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    match images.iter().find(|p| utm_name(p).is_none()) {
        Some(path) => Err(DataError::NoCoordinates { path: path.clone() }),
        None => Ok(images),
    }
}

/// The image files of one folder, in no order; anything else but hidden files is an error.
fn list_files(dir: &Path, what: &'static str) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        let root = dir.parent().unwrap_or(dir);
        return Err(DataError::MissingFolder {
            path: root.to_owned(),
            what,
        });
    }
    let mut images = Vec::new();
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
        // Follows links: a dangling link or a loop is named with the OS's reason.
        let meta = fs::metadata(&path).map_err(|e| DataError::io(&path, e))?;
        if !is_image || !meta.is_file() {
            return Err(DataError::NotAnImage {
                path,
                expected: "png, jpg, bmp, tif, ppm, webp",
            });
        }
        images.push(path);
    }
    if images.is_empty() {
        return Err(DataError::EmptyFolder {
            path: dir.to_owned(),
        });
    }
    Ok(images)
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

/// The first line of the text [`content_checksum`] hashes; it changes whenever the definition
/// of a dataset's identity does.
pub const CONTENT_CHECKSUM_VERSION: &str = "vpr-dataset-content 1";

/// A dataset's identity: sha256 over its decoded content, not over its files' bytes, so that a
/// dataset re-encoded by another PNG encoder, renamed (`1.png` to `0000001.png`) or derived
/// again from its public source keeps its identity while any changed pixel or ground-truth row
/// changes it.
///
/// The hashed text is [`CONTENT_CHECKSUM_VERSION`] on a line, then for `query` and `ref` in turn
/// a line `SIDE COUNT` and one line per image in the dataset's order, `WIDTH HEIGHT COLOUR
/// SHA256` (the colour type as the `image` crate names it, e.g. `Rgb8`, and the sha256 of the
/// decoded pixel bytes, rows top to bottom, channels interleaved), then `ground-truth ROWS` and
/// one line per query `QUERY:` followed by ` REF` for each correct reference in ascending order,
/// as read from the ground-truth file (before fitting it to the dataset). Every line ends with
/// `\n`. JPEGs are decoded by libjpeg-turbo ([`load_image`]), so the identity is that of the
/// pixels OpenCV and Pillow see; other files in the folder (a `ReadMe.txt`) are not part of it.
pub fn content_checksum(root: &Path) -> Result<String> {
    let queries = list_images(&query_dir(root), "query")?;
    let refs = list_images(&ref_dir(root), "ref")?;
    let ground_truth = GroundTruth::read(&ground_truth_path(root)?)?;
    let (text, _) = content_text(&queries, &refs, &ground_truth, &|| {})?;
    Ok(sha256_hex(text.as_bytes()))
}

/// A stamp of files as they lie on disk: sha256 over one line `PATH BYTES MTIME_NS` per file
/// (on Unix also the inode and the status-change time, which copies that keep modification
/// times, `cp -p`, `rsync -a`, `tar`, still change), in the order given. Equal stamps mean none
/// of the files was rewritten, as make and cargo assume, so that what was computed from their
/// content ([`content_checksum`]) can be kept and found again by the stamp instead of reading
/// every file.
pub fn files_stamp<'a>(paths: impl IntoIterator<Item = &'a Path>) -> Result<String> {
    let mut text = String::new();
    for path in paths {
        let meta = fs::metadata(path).map_err(|e| DataError::io(path, e))?;
        let mtime = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        text.push_str(&format!("{} {} {mtime}", path.display(), meta.len()));
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            text.push_str(&format!(
                " {} {}.{}",
                meta.ino(),
                meta.ctime(),
                meta.ctime_nsec()
            ));
        }
        text.push('\n');
    }
    Ok(sha256_hex(text.as_bytes()))
}

/// The text [`content_checksum`] hashes, and each image's size in the dataset's order; `tick`
/// after each image.
fn content_text(
    queries: &[PathBuf],
    refs: &[PathBuf],
    ground_truth: &GroundTruth,
    tick: &(dyn Fn() + Sync),
) -> Result<(String, Vec<(u32, u32)>)> {
    let mut text = format!("{CONTENT_CHECKSUM_VERSION}\n");
    let mut sizes = Vec::with_capacity(queries.len() + refs.len());
    for (side, paths) in [("query", queries), ("ref", refs)] {
        let lines = paths
            .par_iter()
            .map(|p| {
                let line = image_line(p);
                tick();
                line
            })
            .collect::<Result<Vec<_>>>()?;
        text.push_str(&format!("{side} {}\n", paths.len()));
        for (line, size) in lines {
            text.push_str(&line);
            sizes.push(size);
        }
    }
    text.push_str(&ground_truth_lines(ground_truth));
    Ok((text, sizes))
}

/// One image's line of [`content_checksum`]'s text, and its size.
fn image_line(path: &Path) -> Result<(String, (u32, u32))> {
    let image = load_image(path)?;
    let line = format!(
        "{} {} {:?} {}\n",
        image.width(),
        image.height(),
        image.color(),
        sha256_hex(image.as_bytes())
    );
    Ok((line, (image.width(), image.height())))
}

/// The ground-truth part of [`content_checksum`]'s text.
fn ground_truth_lines(ground_truth: &GroundTruth) -> String {
    use std::fmt::Write as _;
    let mut text = format!("ground-truth {}\n", ground_truth.n_queries());
    for q in 0..ground_truth.n_queries() {
        let _ = write!(text, "{q}:");
        for r in ground_truth.correct(q) {
            let _ = write!(text, " {r}");
        }
        text.push('\n');
    }
    text
}

/// The sha256 of `bytes`, as lower-case hex: the toolkit's one spelling of a checksum (artifact
/// records, dataset content, database files).
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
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

    #[cfg(unix)]
    #[test]
    fn a_device_is_not_read_as_an_image() {
        let e = load_image(Path::new("/dev/zero")).unwrap_err().to_string();
        assert_eq!(e, "/dev/zero: not a regular file, not an image");
    }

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
    fn a_missing_file_is_an_error_not_a_shift() {
        // Four references, the ground truth matching query i to reference i; then ref 1 goes.
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        for side in ["query", "ref"] {
            fs::create_dir(root.join(side)).unwrap();
            for i in 0..4 {
                png(
                    &root.join(side).join(format!("{i:07}.png")),
                    [i as u8; 6],
                    true,
                );
            }
        }
        fs::write(
            root.join("ground_truth.csv"),
            "query,refs\n0,0\n1,1\n2,2\n3,3\n",
        )
        .unwrap();
        assert_eq!(Dataset::open(root).unwrap().n_refs(), 4);
        fs::remove_file(root.join("ref/0000001.png")).unwrap();
        let msg = Dataset::open(root).unwrap_err().to_string();
        let (ref_dir, before) = (root.join("ref"), root.join("ref/0000000.png"));
        assert_eq!(
            msg,
            format!(
                "{}: no image is numbered 1 (the one before is {}); a missing file would shift \
                 every later index against the ground truth, so gaps are allowed only where asked \
                 for (`--allow-gaps`, or `allow_gaps = true` in the dataset's manifest entry)",
                ref_dir.join("0000002.png").display(),
                before.display()
            )
        );
        // Allowed, the gap is accepted but the ground truth's reference 3 is past the end.
        let msg = Dataset::open_with(root, Gaps::Allow)
            .unwrap_err()
            .to_string();
        assert!(
            msg.ends_with("query 3 lists reference 3, but the dataset has 3 references"),
            "{msg}"
        );
        // Numbering may start anywhere: 1-based folders are no gap.
        fs::rename(root.join("ref/0000000.png"), root.join("ref/0000001.png")).unwrap();
        fs::write(
            root.join("ground_truth.csv"),
            "query,refs\n0,0\n1,1\n2,2\n3,2\n",
        )
        .unwrap();
        assert_eq!(Dataset::open(root).unwrap().n_refs(), 3);
    }

    /// Writes a 2x1 RGB PNG with the given pixel values at the given compression.
    fn png(path: &Path, pixels: [u8; 6], fast: bool) {
        use image::codecs::png::{CompressionType, FilterType, PngEncoder};
        let file = fs::File::create(path).unwrap();
        let compression = if fast {
            CompressionType::Fast
        } else {
            CompressionType::Best
        };
        let encoder = PngEncoder::new_with_quality(file, compression, FilterType::NoFilter);
        image::ImageEncoder::write_image(encoder, &pixels, 2, 1, image::ExtendedColorType::Rgb8)
            .unwrap();
    }

    #[test]
    fn checksum_is_of_decoded_content_not_of_files() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        for sub in ["query", "ref"] {
            fs::create_dir(root.join(sub)).unwrap();
        }
        let pixels = [1, 2, 3, 4, 5, 6];
        png(&root.join("query/0.png"), pixels, true);
        png(&root.join("ref/0.png"), [9; 6], true);
        fs::write(root.join("ground_truth.csv"), "query,refs\n0,0\n").unwrap();
        let a = content_checksum(root).unwrap();
        // The documented text, hashed here independently of the implementation.
        let hash = sha256_hex;
        let text = format!(
            "vpr-dataset-content 1\nquery 1\n2 1 Rgb8 {}\nref 1\n2 1 Rgb8 {}\nground-truth 1\n0: 0\n",
            hash(&pixels),
            hash(&[9; 6])
        );
        assert_eq!(a, hash(text.as_bytes()));
        // The one-pass check of an opened dataset gives the same checksum, and the sizes.
        let ticks = std::sync::atomic::AtomicUsize::new(0);
        let (b, stats) = Dataset::open(root)
            .unwrap()
            .checksum_and_stats(&|| {
                ticks.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            })
            .unwrap();
        assert_eq!(
            (b.as_str(), stats.min, stats.max),
            (a.as_str(), (2, 1), (2, 1))
        );
        assert_eq!(ticks.into_inner(), 2);

        // Another encoding of the same pixels, another file name, an extra file: same identity.
        fs::remove_file(root.join("query/0.png")).unwrap();
        png(&root.join("query/0000000.png"), pixels, false);
        fs::write(root.join("ReadMe.txt"), "about").unwrap();
        assert_eq!(content_checksum(root).unwrap(), a);

        // One pixel level, or one ground-truth row, changes it.
        png(&root.join("query/0000000.png"), [1, 2, 3, 4, 5, 7], false);
        assert_ne!(content_checksum(root).unwrap(), a);
        png(&root.join("query/0000000.png"), pixels, false);
        fs::write(root.join("ground_truth.csv"), "query,refs\n0,\n").unwrap();
        assert_ne!(content_checksum(root).unwrap(), a);
    }
}
