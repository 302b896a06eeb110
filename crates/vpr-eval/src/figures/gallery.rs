//! A gallery of matches: per query, a PNG page with the query image, each panel's top-K
//! references framed green (correct) or red (wrong) with their indices and scores, and the
//! first correct reference; and a static `index.html` of thumbnails linking to the pages,
//! which any browser opens from disk.
//!
//! A panel is one ranking of the references: one technique's matrix, a fusion, or a strategy
//! that picks a fusion per query; several panels on a page show strategies side by side
//! (base | ours | best pair). Pages are deterministic: the same inputs give the same bytes.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use image::imageops::FilterType;
use image::{ImageEncoder, Rgb, RgbImage};
use ndarray::ArrayView2;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use rayon::prelude::*;
use vpr_data::Dataset;
use vpr_data::atomic::write_atomic;

use super::{figure_error, register_font, text_style};
use crate::{EvalError, rank_of_first_correct};

/// One ranking of the references shown on every page.
#[derive(Debug, Clone, Copy)]
pub struct Panel<'a> {
    /// Its label (`hog`, `netvlad+hog`, `ours`).
    pub name: &'a str,
    /// Queries × references scores that rank it (higher first, ties to the lower index).
    pub scores: ArrayView2<'a, f32>,
    /// What ran for each query, shown under the label (ours' chosen technique), if anything.
    pub note: Option<&'a [String]>,
}

/// What the gallery shows.
#[derive(Debug, Clone)]
pub struct GalleryParams {
    /// References shown per panel.
    pub k: usize,
    /// Only queries the first panel gets wrong at top-1.
    pub only_wrong: bool,
    /// The queries to consider, in this order (all, in order, when `None`).
    pub queries: Option<Vec<usize>>,
    /// The most pages written; the rest are counted but not drawn.
    pub limit: usize,
}

impl Default for GalleryParams {
    fn default() -> Self {
        GalleryParams {
            k: 5,
            only_wrong: false,
            queries: None,
            limit: 200,
        }
    }
}

/// What [`write_gallery`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GallerySummary {
    /// The queries that have a page, in order.
    pub pages: Vec<usize>,
    /// Queries selected but left out by the limit.
    pub left_out: usize,
    /// `index.html`.
    pub index: PathBuf,
}

/// The marker file that says a folder is a gallery this module wrote, and may be rewritten.
const MARKER: &str = ".vpr-gallery";

/// The most references a panel shows: a page is `K + 2` tiles wide.
pub const MAX_K: usize = 50;

/// Tile size: each image is scaled to fit this box, keeping its aspect.
const TILE: (u32, u32) = (200, 150);
/// Width of the label column, the gap between tiles, and the caption's height below a tile.
const LABEL: u32 = 170;
const GAP: u32 = 12;
const CAPTION: u32 = 44;
const HEADER: u32 = 44;
/// Frame width around a tile.
const FRAME: u32 = 5;
/// Thumbnails are the page scaled by this factor.
const THUMB_SCALE: u32 = 3;

const CORRECT: RGBColor = RGBColor(0, 158, 115);
const WRONG: RGBColor = RGBColor(213, 94, 0);
const QUERY: RGBColor = RGBColor(0, 114, 178);

/// Writes the gallery of `panels` over `ds` into `out`: `pages/query-NNNNNN.png`,
/// `thumbs/query-NNNNNN.png` and `index.html`. `out` must be new, empty, or a gallery written
/// before (it holds the marker file); anything else is refused, so a gallery never replaces
/// files it does not own. Errors when a panel's matrix does not fit the dataset, K is 0, a
/// query is out of range, an image cannot be read, or a file cannot be written.
pub fn write_gallery(
    out: &Path,
    ds: &Dataset,
    panels: &[Panel<'_>],
    params: &GalleryParams,
) -> Result<GallerySummary, EvalError> {
    check(out, ds, panels, params)?;
    register_font().map_err(|reason| figure_error(out, reason))?;
    let mut seen = vec![false; ds.n_queries()];
    let selected: Vec<usize> = params
        .queries
        .clone()
        .unwrap_or_else(|| (0..ds.n_queries()).collect())
        .into_iter()
        .filter(|&q| !std::mem::replace(&mut seen[q], true))
        .filter(|&q| !params.only_wrong || !is_correct(ds, &panels[0], q))
        .collect();
    let pages: Vec<usize> = selected.iter().copied().take(params.limit).collect();
    // Built whole in a temp folder beside `out`, then renamed over it: a failure half-way
    // leaves the previous gallery as it was, and no page of an earlier run stays behind.
    let io = |e: std::io::Error| figure_error(out, e.to_string());
    let parent = vpr_data::atomic::parent_dir(out);
    std::fs::create_dir_all(parent).map_err(io)?;
    let tmp = tempfile::Builder::new()
        .prefix(".tmp-gallery-")
        .tempdir_in(parent)
        .map_err(io)?;
    for dir in ["pages", "thumbs"] {
        std::fs::create_dir_all(tmp.path().join(dir)).map_err(io)?;
    }
    std::fs::write(
        tmp.path().join(MARKER),
        "written by vpr viz; the folder may be rewritten by it\n",
    )
    .map_err(io)?;
    let sizes: Vec<(u32, u32)> = pages
        .par_iter()
        .map(|&q| write_page(tmp.path(), ds, panels, params.k, q))
        .collect::<Result<_, _>>()?;
    let html = index_html(ds, panels, params, &pages, &sizes, selected.len());
    std::fs::write(tmp.path().join("index.html"), html).map_err(io)?;
    if out.exists() {
        std::fs::remove_dir_all(out).map_err(io)?;
    }
    std::fs::rename(tmp.keep(), out).map_err(io)?;
    vpr_data::atomic::sync_dir(parent);
    Ok(GallerySummary {
        left_out: selected.len() - pages.len(),
        pages,
        index: out.join("index.html"),
    })
}

/// The checks [`write_gallery`] makes before it writes anything.
fn check(
    out: &Path,
    ds: &Dataset,
    panels: &[Panel<'_>],
    params: &GalleryParams,
) -> Result<(), EvalError> {
    if panels.is_empty() || params.k == 0 || params.k > MAX_K {
        return Err(figure_error(
            out,
            format!(
                "a gallery needs a panel and 1 ≤ K ≤ {MAX_K} (K is {})",
                params.k
            ),
        ));
    }
    for p in panels {
        if p.scores.dim() != (ds.n_queries(), ds.n_refs()) {
            return Err(figure_error(
                out,
                format!(
                    "panel {} is {}x{} but {} has {} queries and {} references",
                    p.name,
                    p.scores.nrows(),
                    p.scores.ncols(),
                    ds.name(),
                    ds.n_queries(),
                    ds.n_refs()
                ),
            ));
        }
        if let Some(note) = p.note
            && note.len() != ds.n_queries()
        {
            return Err(figure_error(
                out,
                format!("panel {}: {} notes", p.name, note.len()),
            ));
        }
    }
    if let Some(q) = params
        .queries
        .iter()
        .flatten()
        .find(|&&q| q >= ds.n_queries())
    {
        return Err(figure_error(
            out,
            format!(
                "query {q} is out of range: {} has {}",
                ds.name(),
                ds.n_queries()
            ),
        ));
    }
    let owned = out.join(MARKER).is_file();
    let empty = std::fs::read_dir(out).map_or(true, |mut d| d.next().is_none());
    if out.exists() && !(owned || empty && out.is_dir()) {
        return Err(figure_error(
            out,
            "exists and is not a gallery vpr wrote; refusing to write into it".into(),
        ));
    }
    Ok(())
}

/// Whether the panel's top-1 reference for query `q` is correct.
fn is_correct(ds: &Dataset, panel: &Panel<'_>, q: usize) -> bool {
    rank_of_first_correct(panel.scores.row(q), ds.ground_truth().correct(q)) == Some(0)
}

/// Where query `q`'s page and thumbnail go.
fn page_paths(out: &Path, q: usize) -> (PathBuf, PathBuf) {
    let name = format!("query-{q:06}.png");
    (out.join("pages").join(&name), out.join("thumbs").join(name))
}

/// One tile to draw: the image, its frame and its caption.
struct Tile {
    image: RgbImage,
    frame: RGBColor,
    caption: [String; 2],
}

/// Draws and writes query `q`'s page and thumbnail; returns the thumbnail's size.
fn write_page(
    out: &Path,
    ds: &Dataset,
    panels: &[Panel<'_>],
    k: usize,
    q: usize,
) -> Result<(u32, u32), EvalError> {
    let load = |path: &Path| -> Result<RgbImage, EvalError> {
        let img =
            vpr_data::dataset::load_image(path).map_err(|e| figure_error(path, e.to_string()))?;
        Ok(img.resize(TILE.0, TILE.1, FilterType::Triangle).to_rgb8())
    };
    let gt = ds.ground_truth().correct(q);
    let k = k.min(ds.n_refs());
    let mut rows: Vec<(String, Vec<Tile>)> = Vec::new();
    for panel in panels {
        let row = panel.scores.row(q);
        let mut tiles = vec![Tile {
            image: load(&ds.queries()[q])?,
            frame: QUERY,
            caption: [format!("query {q}"), String::new()],
        }];
        for (rank, r) in vpr_fusion::top_k(row, k).into_iter().enumerate() {
            let ok = gt.binary_search(&r).is_ok();
            tiles.push(Tile {
                image: load(&ds.refs()[r])?,
                frame: if ok { CORRECT } else { WRONG },
                caption: [
                    format!("#{} ref {r}", rank + 1),
                    format!("{:.4}{}", row[r], if ok { " correct" } else { "" }),
                ],
            });
        }
        match rank_of_first_correct(row, gt) {
            Some(rank) => {
                // The correct reference holding that rank (ranks are distinct: ties go to the
                // lower index).
                let r = gt
                    .iter()
                    .copied()
                    .filter(|&r| r < row.len())
                    .min_by_key(|&r| rank_of_first_correct(row, &[r]))
                    .unwrap_or(gt[0]);
                tiles.push(Tile {
                    image: load(&ds.refs()[r])?,
                    frame: CORRECT,
                    caption: [
                        format!("first correct: ref {r}"),
                        format!("rank {} · {:.4}", rank + 1, row[r]),
                    ],
                });
            }
            None => tiles.push(Tile {
                image: RgbImage::from_pixel(TILE.0, TILE.1, Rgb([235, 235, 235])),
                frame: WRONG,
                caption: ["no correct reference".into(), String::new()],
            }),
        }
        let label = match panel.note {
            Some(note) => format!("{}\n{}", panel.name, note[q]),
            None => panel.name.to_owned(),
        };
        rows.push((label, tiles));
    }
    let title = format!("{}: query {q} of {}", ds.name(), ds.n_queries());
    let page = draw_page(&title, &rows).map_err(|reason| figure_error(out, reason))?;
    let (page_path, thumb_path) = page_paths(out, q);
    let thumb = image::imageops::resize(
        &page,
        page.width() / THUMB_SCALE,
        page.height() / THUMB_SCALE,
        FilterType::Triangle,
    );
    write_png(&page_path, &page)?;
    write_png(&thumb_path, &thumb)?;
    Ok(thumb.dimensions())
}

/// Lays out and draws a page: a header, then per panel its label and tiles.
fn draw_page(title: &str, rows: &[(String, Vec<Tile>)]) -> Result<RgbImage, String> {
    let n_tiles = rows.iter().map(|r| r.1.len()).max().unwrap_or(0) as u32;
    let width = LABEL + n_tiles * (TILE.0 + GAP) + GAP;
    let row_height = TILE.1 + CAPTION + GAP;
    let height = HEADER + rows.len() as u32 * row_height + GAP;
    let mut canvas = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    // Images first, straight into the buffer; then frames and text by plotters over them.
    let origin = |row: usize, col: usize| {
        (
            LABEL + col as u32 * (TILE.0 + GAP),
            HEADER + row as u32 * row_height,
        )
    };
    for (i, (_, tiles)) in rows.iter().enumerate() {
        for (j, tile) in tiles.iter().enumerate() {
            let (x, y) = origin(i, j);
            let dx = TILE.0.saturating_sub(tile.image.width()) / 2;
            let dy = TILE.1.saturating_sub(tile.image.height()) / 2;
            image::imageops::overlay(
                &mut canvas,
                &tile.image,
                i64::from(x + dx),
                i64::from(y + dy),
            );
        }
    }
    {
        let (w, h) = canvas.dimensions();
        let root = BitMapBackend::with_buffer(canvas.as_mut(), (w, h)).into_drawing_area();
        let err = |e: DrawingAreaErrorKind<_>| e.to_string();
        root.draw(&Text::new(
            title.to_owned(),
            (GAP as i32, (HEADER / 2) as i32),
            text_style(20, Pos::new(HPos::Left, VPos::Center)),
        ))
        .map_err(err)?;
        for (i, (label, tiles)) in rows.iter().enumerate() {
            let (_, y) = origin(i, 0);
            for (l, line) in label.lines().enumerate() {
                root.draw(&Text::new(
                    line.to_owned(),
                    (GAP as i32, y as i32 + 12 + 22 * l as i32),
                    text_style(
                        if l == 0 { 18 } else { 14 },
                        Pos::new(HPos::Left, VPos::Top),
                    ),
                ))
                .map_err(err)?;
            }
            for (j, tile) in tiles.iter().enumerate() {
                let (x, y) = origin(i, j);
                let (x, y) = (x as i32, y as i32);
                for f in 0..FRAME as i32 {
                    root.draw(&Rectangle::new(
                        [
                            (x + f, y + f),
                            (x + TILE.0 as i32 - 1 - f, y + TILE.1 as i32 - 1 - f),
                        ],
                        tile.frame.stroke_width(1),
                    ))
                    .map_err(err)?;
                }
                for (l, line) in tile.caption.iter().enumerate() {
                    root.draw(&Text::new(
                        line.clone(),
                        (x + 2, y + TILE.1 as i32 + 4 + 19 * l as i32),
                        text_style(15, Pos::new(HPos::Left, VPos::Top)),
                    ))
                    .map_err(err)?;
                }
            }
        }
        root.present().map_err(err)?;
    }
    Ok(canvas)
}

/// Encodes and writes a PNG atomically.
fn write_png(path: &Path, image: &RgbImage) -> Result<(), EvalError> {
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| figure_error(path, e.to_string()))?;
    write_atomic(path, |w| w.write_all(&png)).map_err(|e| figure_error(path, e.to_string()))
}

/// Escapes text for HTML.
fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The gallery's `index.html`: a summary, then a thumbnail per page linking to it. A small
/// script counts the images that loaded once the page has, and says so at the top (and in the
/// body's `data-loaded` and `data-images`, which the gallery's browser test reads).
fn index_html(
    ds: &Dataset,
    panels: &[Panel<'_>],
    params: &GalleryParams,
    pages: &[usize],
    sizes: &[(u32, u32)],
    selected: usize,
) -> String {
    let names: Vec<String> = panels.iter().map(|p| escape(p.name)).collect();
    let mut html = String::new();
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <title>matches: {dataset}</title>\n<style>\n\
         body {{ font-family: sans-serif; margin: 1.5em; color: #222; }}\n\
         .grid {{ display: flex; flex-wrap: wrap; gap: 14px; }}\n\
         figure {{ margin: 0; }} figcaption {{ font-size: 13px; }}\n\
         .wrong {{ color: #d55e00; }} .right {{ color: #009e73; }}\n\
         img {{ border: 1px solid #ccc; }}\n</style>\n</head>\n<body>\n\
         <h1>Matches on {dataset}</h1>\n<p>{panels}: top {k} references per query; green frames are \
         correct references, red wrong ones, the last tile is the first correct reference. {shown} \
         of {selected} selected queries{only}{limit}; click a thumbnail for its page.</p>\n\
         <p id=\"status\">loading images…</p>\n<div class=\"grid\">\n",
        dataset = escape(ds.name()),
        panels = names.join(" | "),
        k = params.k,
        shown = pages.len(),
        only = if params.only_wrong {
            format!(" (those {} gets wrong)", names[0])
        } else {
            String::new()
        },
        limit = if pages.len() < selected {
            format!(", the first {} shown", pages.len())
        } else {
            String::new()
        },
    );
    for (&q, &(w, h)) in pages.iter().zip(sizes) {
        let verdicts: Vec<String> = panels
            .iter()
            .zip(&names)
            .map(|(p, name)| {
                if is_correct(ds, p, q) {
                    format!("<span class=\"right\">{name} right</span>")
                } else {
                    format!("<span class=\"wrong\">{name} wrong</span>")
                }
            })
            .collect();
        let _ = writeln!(
            html,
            "<figure><a href=\"pages/query-{q:06}.png\"><img src=\"thumbs/query-{q:06}.png\" \
             width=\"{w}\" height=\"{h}\" alt=\"query {q}\"></a>\
             <figcaption>query {q}: {}</figcaption></figure>",
            verdicts.join(" ")
        );
    }
    html.push_str(
        "</div>\n<script>\nwindow.addEventListener('load', function () {\n\
         var images = Array.prototype.slice.call(document.images);\n\
         var loaded = images.filter(function (i) { return i.complete && i.naturalWidth > 0; });\n\
         document.body.dataset.images = images.length;\n\
         document.body.dataset.loaded = loaded.length;\n\
         document.getElementById('status').textContent =\n\
         loaded.length + ' of ' + images.length + ' images loaded';\n});\n</script>\n\
         </body>\n</html>\n",
    );
    html
}

/// One tile of [`example_panels`].
#[derive(Debug, Clone)]
pub struct ExampleTile<'a> {
    /// The image, or `None` for an empty tile (a query without a true match).
    pub image: Option<&'a Path>,
    /// Two caption lines.
    pub caption: [String; 2],
    /// Framed green when `Some(true)`, red when `Some(false)`, blue (a query) when `None`.
    pub correct: Option<bool>,
}

/// One labelled row of tiles of [`example_panels`].
#[derive(Debug, Clone)]
pub struct ExampleRow<'a> {
    /// The label on the left (may hold a second line after a newline).
    pub label: String,
    /// The tiles, left to right.
    pub tiles: Vec<ExampleTile<'a>>,
}

/// Draws rows of framed image tiles with captions into one PNG at `path`: the report's match
/// panels (query | base's match | ours' match | correct reference per row). Errors when there
/// is no row, an image cannot be read, or the file cannot be written.
pub fn example_panels(path: &Path, title: &str, rows: &[ExampleRow<'_>]) -> Result<(), EvalError> {
    if rows.is_empty() {
        return Err(figure_error(path, "no example to draw".into()));
    }
    register_font().map_err(|reason| figure_error(path, reason))?;
    let tiles = rows
        .iter()
        .map(|row| {
            let tiles = row
                .tiles
                .iter()
                .map(|t| {
                    let image = match t.image {
                        Some(p) => vpr_data::dataset::load_image(p)
                            .map_err(|e| figure_error(p, e.to_string()))?
                            .resize(TILE.0, TILE.1, FilterType::Triangle)
                            .to_rgb8(),
                        None => RgbImage::from_pixel(TILE.0, TILE.1, Rgb([235, 235, 235])),
                    };
                    let frame = match t.correct {
                        None => QUERY,
                        Some(true) => CORRECT,
                        Some(false) => WRONG,
                    };
                    Ok(Tile {
                        image,
                        frame,
                        caption: t.caption.clone(),
                    })
                })
                .collect::<Result<Vec<_>, EvalError>>()?;
            Ok((row.label.clone(), tiles))
        })
        .collect::<Result<Vec<_>, EvalError>>()?;
    let page = draw_page(title, &tiles).map_err(|reason| figure_error(path, reason))?;
    write_png(path, &page)
}
