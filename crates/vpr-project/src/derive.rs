//! Recipes: how a dataset is derived from its public sources (a `[dataset.recipe]` table).
//!
//! - `copy`: a folder of a source as it is (VPR-Bench's corridor), less the files `exclude`
//!   names, optionally with the ground truth taken from another path.
//! - `triptych`: CoHOG's published result figures, each `i.jpg` a Query | Retrieved |
//!   Ground-Truth triptych; query `i` is the first panel and reference `i` the third (the panel
//!   rule is [`cut_panels`]), the ground truth copied from VPR-Bench.
//! - `paired-frames`: two folders of frames of one route in two conditions (seqslam's Nordland
//!   winter and summer): the file names present in both, sorted, every `every`-th; the first
//!   folder gives the queries, the second the references, copied byte for byte; the ground truth
//!   of query `q` is references `q - tolerance ..= q + tolerance` within range, written in
//!   VPR-Bench's pickled format.
//!
//! A recipe writes into a fresh folder; the caller verifies the result against the manifest's
//! content checksum before moving it into the data root.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};

use image::RgbImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use vpr_data::dataset::{GROUND_TRUTH_FILES, load_image};
use vpr_data::{DataError, GroundTruth};

use crate::{ProjectError, Result};

/// A file or folder inside an unpacked source.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourcePath {
    /// The source's name (a `[[source]]` table).
    pub source: String,
    /// The path below the source's `<repo>-<commit>/` folder.
    pub path: String,
}

/// How a dataset is derived from its sources.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Recipe {
    /// A dataset folder of a source as it is.
    Copy {
        /// The folder (holding `query/`, `ref/` and the ground truth).
        from: SourcePath,
        /// File names left out (e.g. `ReadMe.txt`).
        #[serde(default)]
        exclude: Vec<String>,
        /// The ground truth from elsewhere instead of the folder's own.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        ground_truth: Option<SourcePath>,
    },
    /// Query and reference panels cut from result triptychs.
    Triptych {
        /// The folder of `0.jpg`, `1.jpg`, … triptychs.
        from: SourcePath,
        /// The ground-truth file (`ground_truth_new.npy`) copied as it is.
        ground_truth: SourcePath,
    },
    /// Frames present in two folders of one route, every `every`-th.
    PairedFrames {
        /// The query frames' folder.
        queries: SourcePath,
        /// The reference frames' folder.
        refs: SourcePath,
        /// Keep frames 0, every, 2·every, … of the sorted common names.
        every: usize,
        /// Ground truth: references within this many kept frames of the query's.
        tolerance: usize,
    },
}

impl Recipe {
    /// The sources the recipe reads.
    pub fn sources(&self) -> Vec<&str> {
        let mut out: Vec<&str> = match self {
            Recipe::Copy {
                from, ground_truth, ..
            } => std::iter::once(from)
                .chain(ground_truth)
                .map(|p| p.source.as_str())
                .collect(),
            Recipe::Triptych { from, ground_truth } => {
                vec![from.source.as_str(), ground_truth.source.as_str()]
            }
            Recipe::PairedFrames { queries, refs, .. } => {
                vec![queries.source.as_str(), refs.source.as_str()]
            }
        };
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Checks the recipe's parameters; `Err` holds the reason.
    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        if let Recipe::PairedFrames { every: 0, .. } = self {
            return Err("recipe `paired-frames`: `every` must be at least 1".into());
        }
        Ok(())
    }

    /// Derives the dataset `dataset` into the folder `out` (which must not exist), reading each
    /// source from the folder `root` gives for its name.
    pub fn apply(
        &self,
        dataset: &str,
        root: &dyn Fn(&str) -> Result<PathBuf>,
        out: &Path,
    ) -> Result<()> {
        let resolve = |p: &SourcePath| -> Result<PathBuf> { Ok(root(&p.source)?.join(&p.path)) };
        let ctx = Ctx { dataset, out };
        for sub in ["query", "ref"] {
            let dir = out.join(sub);
            fs::create_dir_all(&dir).map_err(|e| ProjectError::io(&dir, e))?;
        }
        match self {
            Recipe::Copy {
                from,
                exclude,
                ground_truth,
            } => {
                let from = resolve(from)?;
                ctx.copy_folder(&from, exclude)?;
                if let Some(gt) = ground_truth {
                    ctx.copy_ground_truth(&resolve(gt)?)?;
                }
                Ok(())
            }
            Recipe::Triptych { from, ground_truth } => {
                ctx.cut_triptychs(&resolve(from)?)?;
                ctx.copy_ground_truth(&resolve(ground_truth)?)
            }
            Recipe::PairedFrames {
                queries,
                refs,
                every,
                tolerance,
            } => ctx.pair_frames(&resolve(queries)?, &resolve(refs)?, *every, *tolerance),
        }
    }
}

/// What every step of a recipe needs: the dataset's name for errors and the output folder.
struct Ctx<'a> {
    dataset: &'a str,
    out: &'a Path,
}

impl Ctx<'_> {
    fn fail(&self, path: &Path, reason: impl Into<String>) -> ProjectError {
        ProjectError::Derive {
            dataset: self.dataset.to_owned(),
            path: path.to_owned(),
            reason: reason.into(),
        }
    }

    fn copy_file(&self, from: &Path, to: &Path) -> Result<()> {
        if !from.is_file() {
            return Err(self.fail(from, "no such file in the source"));
        }
        fs::copy(from, to).map_err(|e| ProjectError::io(from, e))?;
        Ok(())
    }

    /// Copies `from/query/*`, `from/ref/*` and the top-level files but the excluded ones.
    fn copy_folder(&self, from: &Path, exclude: &[String]) -> Result<()> {
        if !from.is_dir() {
            return Err(self.fail(from, "no such folder in the source"));
        }
        for sub in ["", "query", "ref"] {
            let dir = from.join(sub);
            for entry in read_dir_sorted(&dir)? {
                let name = entry.file_name().and_then(|n| n.to_str()).unwrap_or("");
                if entry.is_dir() || exclude.iter().any(|x| x == name) {
                    continue;
                }
                self.copy_file(&entry, &self.out.join(sub).join(name))?;
            }
        }
        Ok(())
    }

    /// Copies a ground-truth file, keeping its name (`ground_truth_new.npy` or `.csv`).
    fn copy_ground_truth(&self, from: &Path) -> Result<()> {
        let name = from.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if !GROUND_TRUTH_FILES.contains(&name) {
            return Err(self.fail(
                from,
                format!(
                    "not a ground-truth file (expected {})",
                    GROUND_TRUTH_FILES.join(" or ")
                ),
            ));
        }
        self.copy_file(from, &self.out.join(name))
    }

    /// Cuts query and reference panels from `from/0.jpg`, `from/1.jpg`, ….
    fn cut_triptychs(&self, from: &Path) -> Result<()> {
        if !from.is_dir() {
            return Err(self.fail(from, "no such folder in the source"));
        }
        let mut indices = BTreeSet::new();
        for path in read_dir_sorted(from)? {
            let index = path
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse::<usize>().ok())
                .filter(|_| path.extension().is_some_and(|e| e == "jpg"));
            match index {
                Some(i) => {
                    indices.insert(i);
                }
                None => return Err(self.fail(&path, "not a triptych (expected N.jpg)")),
            }
        }
        let n = indices.len();
        if let Some(gap) = (0..n).find(|i| !indices.contains(i)) {
            return Err(self.fail(from, format!("{n} triptychs but {gap}.jpg is missing")));
        }
        (0..n).into_par_iter().try_for_each(|i| {
            let path = from.join(format!("{i}.jpg"));
            let rgb = load_image(&path)?.to_rgb8();
            let panels = cut_panels(&rgb).map_err(|reason| self.fail(&path, reason))?;
            let name = format!("{i:07}.png");
            save_png(&panels[0], &self.out.join("query").join(&name))?;
            save_png(&panels[2], &self.out.join("ref").join(&name))
        })
    }

    /// Pairs the frames of two folders and writes the ground truth.
    fn pair_frames(
        &self,
        queries: &Path,
        refs: &Path,
        every: usize,
        tolerance: usize,
    ) -> Result<()> {
        let names = |dir: &Path| -> Result<BTreeSet<String>> {
            if !dir.is_dir() {
                return Err(self.fail(dir, "no such folder in the source"));
            }
            Ok(read_dir_sorted(dir)?
                .into_iter()
                .filter(|p| p.is_file())
                .filter_map(|p| p.file_name().and_then(|n| n.to_str()).map(str::to_owned))
                .collect())
        };
        let (q_names, r_names) = (names(queries)?, names(refs)?);
        let kept: Vec<&String> = q_names.intersection(&r_names).step_by(every).collect();
        if kept.is_empty() {
            return Err(self.fail(
                queries,
                format!("no file name is also in {}", refs.display()),
            ));
        }
        for (i, name) in kept.iter().enumerate() {
            let ext = Path::new(name.as_str())
                .extension()
                .and_then(|e| e.to_str())
                .unwrap_or("png");
            let target = format!("{i:07}.{ext}");
            self.copy_file(&queries.join(name), &self.out.join("query").join(&target))?;
            self.copy_file(&refs.join(name), &self.out.join("ref").join(&target))?;
        }
        let n = kept.len();
        let rows = (0..n)
            .map(|q| (q.saturating_sub(tolerance)..=(q + tolerance).min(n - 1)).collect())
            .collect();
        let path = self.out.join(GROUND_TRUTH_FILES[0]);
        Ok(GroundTruth::from_rows(&path, rows).write_vpr_bench(&path)?)
    }
}

/// The panel column ranges `[x0, x1)` of a triptych: CoHOG's figures come in two layouts, told
/// apart by their width.
fn panel_columns(width: u32) -> [(u32, u32); 3] {
    if width < 380 {
        [(33, 132), (151, 250), (269, 368)]
    } else {
        [(39, 138), (157, 256), (276, 375)]
    }
}

/// Pillow's `convert("L")` of one RGB pixel (ITU-R 601-2 luma in 16-bit fixed point, rounded).
fn pillow_luma([r, g, b]: [u8; 3]) -> u8 {
    ((u32::from(r) * 19595 + u32::from(g) * 38470 + u32::from(b) * 7471 + 0x8000) >> 16) as u8
}

/// Cuts the three panels of a triptych, the rule the shared copies were made by: in grey
/// (Pillow's luma), for each column range `[x0, x1)` a row is "on" when more than half of its
/// pixels in `[x0 + 2, x1 − 2)` are below 245; the longest run of on-rows `[y0, y1)` (the first
/// on ties) bounds the panel, which is the box `x ∈ [x0 + 1, x1 − 1)`, `y ∈ [y0 + 1, y1 − 1)`
/// of the RGB image.
pub fn cut_panels(rgb: &RgbImage) -> std::result::Result<[RgbImage; 3], String> {
    let (width, height) = rgb.dimensions();
    let columns = panel_columns(width);
    let last = columns[2].1;
    if width < last {
        return Err(format!(
            "{width} px wide, narrower than the panels ({last} px)"
        ));
    }
    let cut = |(x0, x1): (u32, u32)| -> std::result::Result<RgbImage, String> {
        let span = x1 - x0 - 4;
        let on = |y: u32| {
            let dark = (x0 + 2..x1 - 2)
                .filter(|&x| pillow_luma(rgb.get_pixel(x, y).0) < 245)
                .count() as u32;
            2 * dark > span
        };
        let (mut best, mut run_start) = ((0, 0), None);
        for y in 0..=height {
            match (y < height && on(y), run_start) {
                (true, None) => run_start = Some(y),
                (false, Some(s)) => {
                    if y - s > best.1 - best.0 {
                        best = (s, y);
                    }
                    run_start = None;
                }
                _ => {}
            }
        }
        let (y0, y1) = best;
        if y1 < y0 + 3 {
            return Err(format!("no panel found in columns {x0}..{x1}"));
        }
        Ok(image::imageops::crop_imm(rgb, x0 + 1, y0 + 1, x1 - x0 - 2, y1 - y0 - 2).to_image())
    };
    Ok([cut(columns[0])?, cut(columns[1])?, cut(columns[2])?])
}

/// Writes an RGB image as PNG.
fn save_png(image: &RgbImage, path: &Path) -> Result<()> {
    image.save(path).map_err(|error| {
        DataError::Image {
            path: path.to_owned(),
            error,
        }
        .into()
    })
}

/// The entries of a folder, sorted by name.
fn read_dir_sorted(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = fs::read_dir(dir)
        .map_err(|e| ProjectError::io(dir, e))?
        .map(|e| e.map(|e| e.path()).map_err(|e| ProjectError::io(dir, e)))
        .collect::<Result<Vec<_>>>()?;
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn luma_is_pillows() {
        // Values from Pillow 13: Image.new("RGB", (1, 1), c).convert("L").getpixel((0, 0)).
        assert_eq!(pillow_luma([255, 255, 255]), 255);
        assert_eq!(pillow_luma([255, 0, 0]), 76);
        assert_eq!(pillow_luma([0, 255, 0]), 150);
        assert_eq!(pillow_luma([0, 0, 255]), 29);
        assert_eq!(pillow_luma([12, 200, 77]), 130);
    }

    /// A white triptych with dark panels at known rows.
    #[test]
    fn panels_follow_the_longest_dark_run() {
        let mut rgb = RgbImage::from_pixel(370, 60, image::Rgb([255, 255, 255]));
        for (i, &(x0, x1)) in panel_columns(370).iter().enumerate() {
            // A short dark run, then a longer one: the longer is the panel.
            for y in (2..5).chain(10 + i as u32..40) {
                for x in x0..x1 {
                    rgb.put_pixel(x, y, image::Rgb([10, 10, 10]));
                }
            }
        }
        let panels = cut_panels(&rgb).unwrap();
        for (i, p) in panels.iter().enumerate() {
            assert_eq!(p.dimensions(), (97, 40 - (10 + i as u32) - 2));
        }
        let narrow = RgbImage::new(300, 10);
        assert!(cut_panels(&narrow).unwrap_err().contains("narrower"));
    }
}
