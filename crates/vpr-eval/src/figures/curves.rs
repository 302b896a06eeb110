//! Figures of any similarity matrix: precision–recall curves of several techniques and fusions
//! on one plot ([`pr_curves`]), and a similarity heatmap with the ground truth over it
//! ([`similarity_map`]), each as `STEM.png` and `STEM.svg`.

use std::path::Path;

use ndarray::ArrayView2;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use vpr_data::GroundTruth;

use super::{DrawResult, Figure, LEGEND_WIDTH, PALETTE, SIZE, figure_error, render, text_style};
use crate::{EvalError, PrCurve};

/// One named curve of [`pr_curves`].
#[derive(Debug, Clone, Copy)]
pub struct NamedCurve<'a> {
    /// The legend's label (a technique, or a fusion such as `netvlad+hog`).
    pub name: &'a str,
    /// Its curve of top-1 retrievals.
    pub curve: &'a PrCurve,
}

/// Precision (y) against recall (x) of each curve, in VPR-Bench's definition (top-1 retrievals,
/// thresholds over their scores), with each curve's AUC in the legend. Errors when there is
/// no curve or a file cannot be written.
pub fn pr_curves(stem: &Path, title: &str, curves: &[NamedCurve<'_>]) -> Result<(), EvalError> {
    if curves.is_empty() {
        return Err(figure_error(stem, "no curve to draw".into()));
    }
    render(stem, &PrFigure { title, curves })
}

struct PrFigure<'a> {
    title: &'a str,
    curves: &'a [NamedCurve<'a>],
}

impl Figure for PrFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (SIZE.0, 700)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let (plot, legend) = root.split_horizontally(SIZE.0 - LEGEND_WIDTH - 60);
        let mut chart = ChartBuilder::on(&plot)
            .caption(self.title, (super::FONT, 22))
            .margin(16)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..1f64, 0f64..1.02f64)?;
        chart
            .configure_mesh()
            .x_desc("recall")
            .y_desc("precision")
            .label_style((super::FONT, 15))
            .axis_desc_style((super::FONT, 17))
            .draw()?;
        let mut entries = Vec::new();
        for (i, c) in self.curves.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            chart.draw_series(LineSeries::new(
                c.curve.points.iter().map(|p| (p.recall, p.precision)),
                colour.stroke_width(2),
            ))?;
            entries.push((format!("{} (AUC {:.3})", c.name, c.curve.auc()), colour));
        }
        let labels: Vec<(&str, RGBColor)> = entries.iter().map(|(l, c)| (l.as_str(), *c)).collect();
        super::draw_legend(&legend, &labels, (10, 80))
    }
}

/// The most cells drawn along either axis: a larger matrix is shown by block maxima, so that a
/// 10,000-reference map is still a readable picture and an SVG of a few megabytes.
pub const MAX_CELLS: usize = 160;

/// A heatmap of `similarity` (queries down, references across, each query's row min–max
/// normalised so techniques of any scale compare), the ground truth's correct references
/// outlined in red and each query's best reference marked in white: along a route, a technique
/// that works draws a bright diagonal inside the red band. Larger matrices are shown by block
/// maxima of at most [`MAX_CELLS`] cells per axis. Errors when the matrix is empty, not finite,
/// or of another query count than the ground truth.
pub fn similarity_map(
    stem: &Path,
    title: &str,
    similarity: ArrayView2<'_, f32>,
    ground_truth: Option<&GroundTruth>,
) -> Result<(), EvalError> {
    let (n_q, n_r) = similarity.dim();
    if n_q == 0 || n_r == 0 {
        return Err(figure_error(stem, "the similarity matrix is empty".into()));
    }
    if let Some(gt) = ground_truth
        && gt.n_queries() != n_q
    {
        return Err(EvalError::QueryCount {
            rows: n_q,
            n_queries: gt.n_queries(),
            path: gt.path().display().to_string(),
        });
    }
    if let Some(query) = similarity
        .outer_iter()
        .position(|row| row.iter().any(|v| !v.is_finite()))
    {
        return Err(EvalError::NonFiniteScore { query });
    }
    let (bq, br) = (n_q.div_ceil(MAX_CELLS), n_r.div_ceil(MAX_CELLS));
    let (cq, cr) = (n_q.div_ceil(bq), n_r.div_ceil(br));
    let mut cells = vec![f64::NEG_INFINITY; cq * cr];
    let mut truth = vec![false; cq * cr];
    let mut best = vec![false; cq * cr];
    for (q, row) in similarity.outer_iter().enumerate() {
        let (lo, hi) = row
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let span = f64::from(hi - lo);
        let top = vpr_fusion::argmax(row).unwrap_or(0);
        for (r, &v) in row.iter().enumerate() {
            let cell = (q / bq) * cr + r / br;
            let norm = if span > 0.0 {
                f64::from(v - lo) / span
            } else {
                0.0
            };
            cells[cell] = cells[cell].max(norm);
        }
        best[(q / bq) * cr + top / br] = true;
        if let Some(gt) = ground_truth {
            for &r in gt.correct(q).iter().filter(|&&r| r < n_r) {
                truth[(q / bq) * cr + r / br] = true;
            }
        }
    }
    render(
        stem,
        &MapFigure {
            title,
            shape: (n_q, n_r),
            grid: (cq, cr),
            block: (bq, br),
            cells,
            truth,
            best,
        },
    )
}

struct MapFigure<'a> {
    title: &'a str,
    /// Queries and references of the matrix.
    shape: (usize, usize),
    /// Cells down and across.
    grid: (usize, usize),
    /// Queries and references per cell.
    block: (usize, usize),
    /// Each cell's largest normalised similarity, row-major.
    cells: Vec<f64>,
    /// Whether a cell holds a correct reference.
    truth: Vec<bool>,
    /// Whether a cell holds a query's best reference.
    best: Vec<bool>,
}

impl Figure for MapFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (900, 890)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let (cq, cr) = self.grid;
        let (bq, br) = self.block;
        let mut chart = ChartBuilder::on(root)
            .caption(self.title, (super::FONT, 20))
            .margin(16)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0..self.shape.1, self.shape.0..0)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("reference")
            .y_desc("query")
            .label_style((super::FONT, 14))
            .axis_desc_style((super::FONT, 16))
            .draw()?;
        let rect = |i: usize, j: usize| {
            let (q0, r0) = (i * bq, j * br);
            let (q1, r1) = (
                ((i + 1) * bq).min(self.shape.0),
                ((j + 1) * br).min(self.shape.1),
            );
            [(r0, q0), (r1, q1)]
        };
        chart.draw_series((0..cq * cr).map(|k| {
            let colour = ViridisRGB::get_color(self.cells[k]);
            Rectangle::new(rect(k / cr, k % cr), colour.filled())
        }))?;
        chart.draw_series(
            (0..cq * cr)
                .filter(|&k| self.truth[k])
                .map(|k| Rectangle::new(rect(k / cr, k % cr), RED.stroke_width(1))),
        )?;
        chart.draw_series((0..cq * cr).filter(|&k| self.best[k]).map(|k| {
            let [(r0, q0), (r1, q1)] = rect(k / cr, k % cr);
            Circle::new(((r0 + r1) / 2, (q0 + q1) / 2), 2, WHITE.filled())
        }))?;
        let note = format!(
            "{} queries × {} references, {}×{} per cell (block maximum); red: correct, white: each query's best",
            self.shape.0, self.shape.1, bq, br
        );
        root.draw(&Text::new(
            note,
            (20, self.size().1 as i32 - 12),
            text_style(13, Pos::new(HPos::Left, VPos::Bottom)),
        ))
    }
}

use plotters::coord::Shift;
