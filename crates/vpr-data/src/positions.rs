//! Ground truth from where the images were taken: UTM coordinates in file names, positions in
//! metres or frame numbers from CSV files.
//!
//! File names in the convention of VPR-methods-evaluation (gmberton) and its dataset
//! downloaders start `@UTM_east@UTM_north@…` (`@0543256.96@4178906.93@10@S@37.75@-122.43@….jpg`);
//! there a query's positives are the references within a radius (25 m by default) in the UTM
//! plane, found by scikit-learn's `radius_neighbors`, and folders are ordered by file name. Here
//! a reference is within the radius when `dx² + dy² ≤ radius²`, found with an R*-tree (`rstar`)
//! so that large maps do not cost queries × references distance computations.
//!
//! # Example
//!
//! ```
//! use vpr_data::positions::{Positions, utm_of_name, within_radius};
//!
//! assert_eq!(utm_of_name("@0000100.00@0004000.50@10@S@.jpg"), Some([100.0, 4000.5]));
//! let refs = Positions::Metres(vec![[0.0, 0.0], [10.0, 0.0], [40.0, 0.0]]);
//! let queries = Positions::Metres(vec![[12.0, 0.0]]);
//! let gt = within_radius("gt", &queries, &refs, 25.0)?;
//! assert_eq!(gt.correct(0), &[0, 1]);
//! # Ok::<(), vpr_data::DataError>(())
//! ```

use std::path::{Path, PathBuf};

use rstar::RTree;
use rstar::primitives::GeomWithData;

use crate::ground_truth::GroundTruth;
use crate::{DataError, Result};

/// Where each image of one side was taken, in the side's order.
#[derive(Debug, Clone, PartialEq)]
pub enum Positions {
    /// Planar coordinates in metres (UTM east and north, or any local frame).
    Metres(Vec<[f64; 2]>),
    /// Frame numbers along one traversal, for datasets aligned frame by frame.
    Frames(Vec<i64>),
}

impl Positions {
    /// Number of images.
    pub fn len(&self) -> usize {
        match self {
            Positions::Metres(p) => p.len(),
            Positions::Frames(f) => f.len(),
        }
    }

    /// Whether there is no image.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The UTM east and north at the start of a file name in VPR-methods-evaluation's convention,
/// `@EAST@NORTH@…`; `None` when the name does not start that way or either is not a finite number.
pub fn utm_of_name(name: &str) -> Option<[f64; 2]> {
    let mut fields = name.strip_prefix('@')?.split('@');
    let east: f64 = fields.next()?.parse().ok()?;
    let north: f64 = fields.next()?.parse().ok()?;
    // A third `@` must follow: `@1@2.jpg` is not in the convention.
    fields.next()?;
    (east.is_finite() && north.is_finite()).then_some([east, north])
}

/// The UTM positions of `images`, from their file names; errors name the first file without.
pub fn utm_of_files(images: &[PathBuf]) -> Result<Positions> {
    images
        .iter()
        .map(|path| {
            path.file_name()
                .and_then(|n| n.to_str())
                .and_then(utm_of_name)
                .ok_or_else(|| DataError::NoCoordinates { path: path.clone() })
        })
        .collect::<Result<_>>()
        .map(Positions::Metres)
}

/// Ground truth with, for each query, the references within `radius` of it: Euclidean metres
/// for [`Positions::Metres`], frames (`|query − reference| ≤ radius`) for [`Positions::Frames`].
/// `path` names the ground truth in later errors. Errors when the radius is not a finite number
/// above 0 (at least 0 for frames), when the two sides are of different kinds, or when a side is empty.
pub fn within_radius(
    path: impl Into<PathBuf>,
    queries: &Positions,
    refs: &Positions,
    radius: f64,
) -> Result<GroundTruth> {
    let path = path.into();
    // A frame tolerance may be 0 (the same frame); a distance in metres must be positive.
    let frames = matches!(refs, Positions::Frames(_));
    if !(radius.is_finite() && (radius > 0.0 || (frames && radius == 0.0))) {
        return Err(DataError::BadRadius { path, radius });
    }
    for (side, p) in [("queries", queries), ("references", refs)] {
        if p.is_empty() {
            return Err(DataError::NoPositions { path, side });
        }
    }
    let rows = match (queries, refs) {
        (Positions::Metres(q), Positions::Metres(r)) => metres_within(q, r, radius),
        (Positions::Frames(q), Positions::Frames(r)) => frames_within(q, r, radius),
        _ => return Err(DataError::PositionKinds { path }),
    };
    Ok(GroundTruth::from_rows(path, rows))
}

/// For each query, the references with `dx² + dy² ≤ radius²`, found through an R*-tree.
fn metres_within(queries: &[[f64; 2]], refs: &[[f64; 2]], radius: f64) -> Vec<Vec<usize>> {
    let tree = RTree::bulk_load(
        refs.iter()
            .enumerate()
            .map(|(i, &p)| GeomWithData::new(p, i))
            .collect(),
    );
    let r2 = radius * radius;
    queries
        .iter()
        .map(|q| {
            let mut near: Vec<usize> = tree
                .locate_within_distance(*q, r2)
                .map(|p| p.data)
                .collect();
            near.sort_unstable();
            near
        })
        .collect()
}

/// For each query, the references whose frame is at most `tolerance` from its own.
fn frames_within(queries: &[i64], refs: &[i64], tolerance: f64) -> Vec<Vec<usize>> {
    let mut sorted: Vec<(i64, usize)> = refs.iter().copied().zip(0..).collect();
    sorted.sort_unstable();
    queries
        .iter()
        .map(|&q| {
            // Frames are integers, so `|q − r| ≤ t` is `q − ⌊t⌋ ≤ r ≤ q + ⌊t⌋`.
            let t = tolerance.floor() as i64;
            let (lo, hi) = (q.saturating_sub(t), q.saturating_add(t));
            let start = sorted.partition_point(|&(f, _)| f < lo);
            let mut near: Vec<usize> = sorted[start..]
                .iter()
                .take_while(|&&(f, _)| f <= hi)
                .map(|&(_, i)| i)
                .collect();
            near.sort_unstable();
            near
        })
        .collect()
}

/// Reads one side's positions from a CSV file with a header: columns `x` and `y` (metres; `east`
/// and `north`, or `easting` and `northing`, are read the same way), or a column `frame`; other
/// columns are ignored; row `i` is image `i` of the side.
pub fn read_positions_csv(path: &Path) -> Result<Positions> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    positions_from_csv(path, &text)
}

/// [`read_positions_csv`] on the file's text; `path` names the file in errors.
pub fn positions_from_csv(path: &Path, text: &str) -> Result<Positions> {
    let mut lines = text
        .trim_start_matches('\u{feff}')
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let line_err = |line: usize, reason: String| DataError::Parse {
        path: path.to_owned(),
        line: line + 1,
        reason,
    };
    let (_, header) = lines
        .next()
        .ok_or_else(|| line_err(0, "the file is empty, expected a header".into()))?;
    let names: Vec<String> = header
        .split(',')
        .map(|c| c.trim().to_ascii_lowercase())
        .collect();
    let column = |wanted: &[&str]| names.iter().position(|n| wanted.contains(&n.as_str()));
    let x = column(&["x", "east", "easting"]);
    let y = column(&["y", "north", "northing"]);
    let frame = column(&["frame"]);
    let field = |cells: &[&'_ str], col: usize, line: usize| -> Result<String> {
        cells.get(col).map(|c| c.trim().to_owned()).ok_or_else(|| {
            line_err(
                line,
                format!("{} fields, column {} is missing", cells.len(), col + 1),
            )
        })
    };
    let positions = match (x, y, frame) {
        (Some(x), Some(y), _) => lines
            .map(|(line, text)| {
                let cells: Vec<&str> = text.split(',').collect();
                let mut xy = [0.0; 2];
                for (slot, col) in xy.iter_mut().zip([x, y]) {
                    let cell = field(&cells, col, line)?;
                    *slot = cell
                        .parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| {
                            line_err(line, format!("`{cell}` is not a finite number"))
                        })?;
                }
                Ok(xy)
            })
            .collect::<Result<_>>()
            .map(Positions::Metres),
        (_, _, Some(frame)) => lines
            .map(|(line, text)| {
                let cells: Vec<&str> = text.split(',').collect();
                let cell = field(&cells, frame, line)?;
                cell.parse::<i64>()
                    .map_err(|_| line_err(line, format!("`{cell}` is not an integer frame")))
            })
            .collect::<Result<_>>()
            .map(Positions::Frames),
        _ => Err(line_err(
            0,
            format!("header `{header}` has neither x and y nor frame columns"),
        )),
    }?;
    if positions.is_empty() {
        return Err(line_err(0, "no positions after the header".into()));
    }
    Ok(positions)
}
