//! Figures of a strategy's results on the combined test set, each written as `STEM.png` and
//! `STEM.svg`: the paper's Fig. 2 ([`success_strips`]), Fig. 3 ([`choice_per_query`]) and Fig. 4
//! ([`selection_share`]).
//!
//! The combined test set is the datasets' queries one after the other, described by a slice of
//! [`DatasetSpan`]s; per-query inputs run over all of them in that order. Text is set in Noto
//! Sans, embedded from the `ttf-noto-sans` crate (Apache-2.0) and laid out by plotters'
//! `ab_glyph` feature, so rendering never depends on the system's fonts and the same input gives
//! byte-identical files. Both files are written atomically ([`write_atomic`]).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use image::ImageEncoder;
use image::codecs::png::PngEncoder;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use vpr_data::atomic::write_atomic;

use crate::EvalError;

pub mod curves;
pub mod gallery;

/// Width and height in pixels of every figure (the SVG's user units are the same pixels).
pub const SIZE: (u32, u32) = (1200, 600);

/// The family name the embedded font is registered under; SVG viewers fall back to their own
/// sans-serif font when they show the file.
const FONT: &str = "sans-serif";

/// Width of the legend column on the right of a figure.
const LEGEND_WIDTH: u32 = 230;

/// The Okabe–Ito palette, distinguishable with the common colour-vision deficiencies.
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(230, 159, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(213, 94, 0),
    RGBColor(240, 228, 66),
    RGBColor(0, 0, 0),
];

/// Colour of a localised query in [`success_strips`].
pub const SUCCESS_COLOUR: (u8, u8, u8) = (0, 158, 115);
/// Colour of a query that was not localised in [`success_strips`].
pub const FAILURE_COLOUR: (u8, u8, u8) = (213, 94, 0);

/// One dataset's run of consecutive queries in the combined test set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatasetSpan<'a> {
    /// The dataset's name, as labelled in the figure.
    pub name: &'a str,
    /// How many of the combined test set's queries belong to it.
    pub queries: usize,
}

/// The colour of candidate `c`, cycling through the palette when there are more than eight.
pub fn candidate_colour(c: usize) -> (u8, u8, u8) {
    let RGBColor(r, g, b) = PALETTE[c % PALETTE.len()];
    (r, g, b)
}

/// Fig. 4: per dataset (x axis), the share of its queries for which each candidate was chosen,
/// as bars stacked in candidate order and a legend of the candidates.
///
/// `chosen[q]` is the index into `candidates` of the candidate chosen for query `q` of the
/// combined test set. Errors when a dataset is empty, the datasets' query counts do not add up
/// to `chosen.len()`, a choice is not a candidate, or a file cannot be written.
pub fn selection_share(
    stem: &Path,
    datasets: &[DatasetSpan<'_>],
    candidates: &[&str],
    chosen: &[usize],
) -> Result<(), EvalError> {
    check_choices(stem, datasets, candidates, chosen)?;
    let mut shares = Vec::with_capacity(datasets.len());
    let mut start = 0;
    for d in datasets {
        let mut counts = vec![0usize; candidates.len()];
        for &c in &chosen[start..start + d.queries] {
            counts[c] += 1;
        }
        shares.push(
            counts
                .iter()
                .map(|&n| n as f64 / d.queries as f64)
                .collect(),
        );
        start += d.queries;
    }
    render(
        stem,
        &SelectionShare {
            datasets,
            candidates,
            shares,
        },
    )
}

/// Fig. 3: along the combined test set (x axis, dataset boundaries marked and labelled), which
/// candidate was chosen for each query: one row and colour per candidate, a mark per query.
///
/// Takes the same arguments as [`selection_share`] and fails the same ways.
pub fn choice_per_query(
    stem: &Path,
    datasets: &[DatasetSpan<'_>],
    candidates: &[&str],
    chosen: &[usize],
) -> Result<(), EvalError> {
    check_choices(stem, datasets, candidates, chosen)?;
    let rows: Vec<Row<'_>> = candidates
        .iter()
        .enumerate()
        .map(|(c, name)| Row {
            label: name,
            marks: runs(chosen.iter().map(|&x| x == c))
                .into_iter()
                .filter(|r| r.2)
                .map(|(a, b, _)| (a, b, PALETTE[c % PALETTE.len()]))
                .collect(),
        })
        .collect();
    render(
        stem,
        &QueryRows {
            datasets,
            rows,
            legend: Vec::new(),
            x_desc: "query of the combined test set (the mark is the chosen candidate)",
        },
    )
}

/// Fig. 2: per query of the combined test set, whether each strategy localised it, as one
/// horizontal strip of coloured cells per strategy (success [`SUCCESS_COLOUR`], failure
/// [`FAILURE_COLOUR`]), with dataset boundaries marked and labelled.
///
/// `success[s][q]` is whether strategy `strategies[s]` localised query `q`. Errors when there is
/// no strategy, `success` does not have one row per strategy, a row's length differs from the
/// datasets' query count, a dataset is empty, or a file cannot be written.
pub fn success_strips(
    stem: &Path,
    datasets: &[DatasetSpan<'_>],
    strategies: &[&str],
    success: &[Vec<bool>],
) -> Result<(), EvalError> {
    let fail = |reason: String| figure_error(stem, reason);
    if strategies.is_empty() {
        return Err(fail("no strategy to draw".into()));
    }
    if success.len() != strategies.len() {
        return Err(fail(format!(
            "{} rows of success for {} strategies",
            success.len(),
            strategies.len()
        )));
    }
    let total = check_datasets(stem, datasets)?;
    if let Some((s, row)) = success.iter().enumerate().find(|(_, r)| r.len() != total) {
        return Err(fail(format!(
            "strategy {} has {} outcomes but the datasets hold {total} queries",
            strategies[s],
            row.len()
        )));
    }
    let (ok, bad) = (rgb(SUCCESS_COLOUR), rgb(FAILURE_COLOUR));
    let rows = strategies
        .iter()
        .zip(success)
        .map(|(name, row)| Row {
            label: name,
            marks: runs(row.iter().copied())
                .into_iter()
                .map(|(a, b, hit)| (a, b, if hit { ok } else { bad }))
                .collect(),
        })
        .collect();
    render(
        stem,
        &QueryRows {
            datasets,
            rows,
            legend: vec![("localised", ok), ("not localised", bad)],
            x_desc: "query of the combined test set",
        },
    )
}

/// Checks the datasets and returns their total number of queries.
fn check_datasets(stem: &Path, datasets: &[DatasetSpan<'_>]) -> Result<usize, EvalError> {
    if datasets.is_empty() {
        return Err(figure_error(stem, "no dataset to draw".into()));
    }
    if let Some(d) = datasets.iter().find(|d| d.queries == 0) {
        return Err(figure_error(
            stem,
            format!("dataset {} has no query", d.name),
        ));
    }
    Ok(datasets.iter().map(|d| d.queries).sum())
}

/// Checks the arguments of [`selection_share`] and [`choice_per_query`].
fn check_choices(
    stem: &Path,
    datasets: &[DatasetSpan<'_>],
    candidates: &[&str],
    chosen: &[usize],
) -> Result<(), EvalError> {
    let total = check_datasets(stem, datasets)?;
    if candidates.is_empty() {
        return Err(figure_error(stem, "no candidate to draw".into()));
    }
    if chosen.len() != total {
        return Err(figure_error(
            stem,
            format!(
                "{} choices but the datasets hold {total} queries",
                chosen.len()
            ),
        ));
    }
    if let Some(q) = chosen.iter().position(|&c| c >= candidates.len()) {
        return Err(figure_error(
            stem,
            format!(
                "query {q} chose candidate {} of {}",
                chosen[q],
                candidates.len()
            ),
        ));
    }
    Ok(())
}

fn figure_error(path: &Path, reason: String) -> EvalError {
    EvalError::Figure {
        path: path.display().to_string(),
        reason,
    }
}

fn rgb((r, g, b): (u8, u8, u8)) -> RGBColor {
    RGBColor(r, g, b)
}

/// Maximal runs of equal values as `(start, end exclusive, value)`, so that a strip is a few
/// rectangles rather than one per query.
fn runs<T: PartialEq + Copy>(values: impl Iterator<Item = T>) -> Vec<(usize, usize, T)> {
    let mut out: Vec<(usize, usize, T)> = Vec::new();
    for (i, v) in values.enumerate() {
        match out.last_mut() {
            Some(last) if last.2 == v => last.1 = i + 1,
            _ => out.push((i, i + 1, v)),
        }
    }
    out
}

/// `STEM.EXT`, keeping any dot already in the stem's name.
fn with_ext(stem: &Path, ext: &str) -> PathBuf {
    let mut name = stem.as_os_str().to_owned();
    name.push(".");
    name.push(ext);
    PathBuf::from(name)
}

/// Registers the embedded font with plotters once per process.
fn register_font() -> Result<(), String> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, ttf_noto_sans::REGULAR).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err("the embedded Noto Sans font does not parse".into())
    }
}

/// A figure that draws itself on any plotters backend, so one drawing makes both files.
trait Figure {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;

    /// Width and height in pixels.
    fn size(&self) -> (u32, u32) {
        SIZE
    }
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// Draws `figure` into an SVG string and an RGB buffer and writes `STEM.svg` and `STEM.png`.
fn render(stem: &Path, figure: &impl Figure) -> Result<(), EvalError> {
    register_font().map_err(|reason| figure_error(stem, reason))?;
    let (svg_path, png_path) = (with_ext(stem, "svg"), with_ext(stem, "png"));
    let size = figure.size();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        figure
            .draw(&root)
            .and_then(|()| root.present())
            .map_err(|e| figure_error(&svg_path, e.to_string()))?;
    }
    let (w, h) = size;
    let mut pixels = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        figure
            .draw(&root)
            .and_then(|()| root.present())
            .map_err(|e| figure_error(&png_path, e.to_string()))?;
    }
    let mut png = Vec::new();
    PngEncoder::new(&mut png)
        .write_image(&pixels, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| figure_error(&png_path, e.to_string()))?;
    write_atomic(&png_path, |f| f.write_all(&png))
        .map_err(|e| figure_error(&png_path, e.to_string()))?;
    write_atomic(&svg_path, |f| f.write_all(svg.as_bytes()))
        .map_err(|e| figure_error(&svg_path, e.to_string()))?;
    Ok(())
}

fn text_style(size: u32, pos: Pos) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font())
        .color(&BLACK)
        .pos(pos)
}

/// A column of coloured squares with labels, top-left at `(x, y)` of `area`.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(&str, RGBColor)],
    (x, y): (i32, i32),
) -> DrawResult<DB> {
    let style = text_style(16, Pos::new(HPos::Left, VPos::Center));
    for (i, (label, colour)) in entries.iter().enumerate() {
        let cy = y + 28 * i as i32;
        area.draw(&Rectangle::new(
            [(x, cy - 8), (x + 16, cy + 8)],
            colour.filled(),
        ))?;
        area.draw(&Text::new(label.to_string(), (x + 24, cy), style.clone()))?;
    }
    Ok(())
}

/// Fig. 4's data: `shares[d][c]`, each dataset's shares summing to 1.
struct SelectionShare<'a> {
    datasets: &'a [DatasetSpan<'a>],
    candidates: &'a [&'a str],
    shares: Vec<Vec<f64>>,
}

impl Figure for SelectionShare<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let (plot, legend) = root.split_horizontally(SIZE.0 - LEGEND_WIDTH);
        let n = self.datasets.len() as f64;
        let mut chart = ChartBuilder::on(&plot)
            .caption(
                "Share of queries for which each candidate was chosen",
                (FONT, 22),
            )
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..n, 0f64..1f64)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            // Only the bold lines at the labelled shares; the default fine grid is noise here.
            .light_line_style(WHITE)
            .x_labels(0)
            .y_labels(11)
            .y_label_formatter(&|v| format!("{v:.1}"))
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .y_desc("share of the dataset's queries")
            .draw()?;
        for (d, shares) in self.shares.iter().enumerate() {
            let x = d as f64;
            let mut bottom = 0.0;
            for (c, &share) in shares.iter().enumerate() {
                let top = bottom + share;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x + 0.15, bottom), (x + 0.85, top)],
                    PALETTE[c % PALETTE.len()].filled(),
                )))?;
                bottom = top;
            }
        }
        let label = text_style(16, Pos::new(HPos::Center, VPos::Top));
        for (d, dataset) in self.datasets.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(d as f64 + 0.5, 0.0));
            root.draw(&Text::new(dataset.name, (px, py + 10), label.clone()))?;
        }
        let entries: Vec<(&str, RGBColor)> = self
            .candidates
            .iter()
            .enumerate()
            .map(|(c, name)| (*name, PALETTE[c % PALETTE.len()]))
            .collect();
        draw_legend(&legend, &entries, (10, 80))
    }
}

/// One labelled row of [`QueryRows`]: coloured runs `(first query, end, colour)`.
struct Row<'a> {
    label: &'a str,
    marks: Vec<(usize, usize, RGBColor)>,
}

/// Figs. 2 and 3: rows of per-query marks over the combined test set, top row first.
struct QueryRows<'a> {
    datasets: &'a [DatasetSpan<'a>],
    rows: Vec<Row<'a>>,
    legend: Vec<(&'a str, RGBColor)>,
    x_desc: &'a str,
}

impl Figure for QueryRows<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let (plot, legend) = root.split_horizontally(SIZE.0 - LEGEND_WIDTH);
        let row_label = text_style(16, Pos::new(HPos::Right, VPos::Center));
        let mut label_width = 0;
        for row in &self.rows {
            label_width = label_width.max(root.estimate_text_size(row.label, &row_label)?.0);
        }
        let total: usize = self.datasets.iter().map(|d| d.queries).sum();
        let n_rows = self.rows.len() as f64;
        let mut chart = ChartBuilder::on(&plot)
            .margin(20)
            .margin_top(60)
            .x_label_area_size(60)
            .y_label_area_size(label_width + 20)
            .build_cartesian_2d(0f64..total as f64, 0f64..n_rows)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .y_labels(0)
            .x_labels(10)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .x_desc(self.x_desc)
            .draw()?;
        for (r, row) in self.rows.iter().enumerate() {
            // The first row is drawn at the top.
            let y = n_rows - 1.0 - r as f64;
            chart.draw_series(row.marks.iter().map(|&(a, b, colour)| {
                Rectangle::new(
                    [(a as f64, y + 0.15), (b as f64, y + 0.85)],
                    colour.filled(),
                )
            }))?;
            let (px, py) = chart.backend_coord(&(0.0, y + 0.5));
            root.draw(&Text::new(row.label, (px - 10, py), row_label.clone()))?;
        }
        let name_style = text_style(16, Pos::new(HPos::Center, VPos::Bottom));
        let mut start = 0;
        for (d, dataset) in self.datasets.iter().enumerate() {
            let end = start + dataset.queries;
            if d > 0 {
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(start as f64, 0.0), (start as f64, n_rows)],
                    BLACK.stroke_width(2),
                )))?;
            }
            let (px, py) = chart.backend_coord(&((start + end) as f64 / 2.0, n_rows));
            root.draw(&Text::new(dataset.name, (px, py - 8), name_style.clone()))?;
            start = end;
        }
        draw_legend(&legend, &self.legend, (10, 80))
    }
}
