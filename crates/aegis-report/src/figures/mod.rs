//! The figures of design §7, drawn with plotters from the typed `summary.json`
//! ([`Summary`]), each as PNG and SVG. Text uses DejaVu Sans, embedded (no
//! system fonts needed), adjusted for plotters' bitmap text (`font`).
//!
//! `layout` holds what the figures share, `labels` places point labels; each
//! figure is one file.

use std::path::Path;

use aegis_analysis::Summary;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use crate::{ReportError, Result};

mod alpha_sweep;
mod auroc_fraction;
mod cost_wedge;
mod font;

/// The font the figures draw with (the embedded DejaVu Sans, its glyph origins
/// pinned for plotters' bitmap text), for other drawings that want the same
/// letters, such as the rollout GIF's key.
pub fn figure_font() -> &'static [u8] {
    font::figure_font()
}
mod forest;
mod labels;
mod layout;
mod recovery_compute;
mod robustness;
mod roc;
mod rtr_bars;
mod strata;
mod strip;
mod timing_budget;

use layout::*;
// The palette shadows plotters' colours of the same names, here and in every figure.
use alpha_sweep::*;
use auroc_fraction::*;
use cost_wedge::*;
use forest::*;
use labels::*;
use layout::{BLUE, GREEN, GREY, ORANGE, RED};
use recovery_compute::*;
use robustness::*;
use roc::*;
use rtr_bars::*;
use strata::*;
use strip::*;
use timing_budget::*;

/// One rendered figure.
#[derive(Clone, Debug)]
pub struct Figure {
    /// File stem (`rtr-bars`, …).
    pub name: String,
    /// What was measured.
    pub caption: String,
    /// The SVG document.
    pub svg: String,
    /// The PNG bytes.
    pub png: Vec<u8>,
}

/// A figure that this input cannot support, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Skipped {
    /// The figure.
    pub name: String,
    /// Why it is not drawn.
    pub reason: String,
}

impl Skipped {
    fn new(name: &str, reason: &str) -> Skipped {
        Skipped {
            name: name.into(),
            reason: reason.into(),
        }
    }
}

/// A chart that can draw on any plotters backend.
trait Plot {
    fn name(&self) -> &'static str;
    fn caption(&self) -> String;
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String>;
}

/// Draws `plot` as SVG and PNG into `dir`; `rgb` is the pixel buffer, reused
/// from figure to figure.
fn render(plot: &impl Plot, dir: &Path, rgb: &mut Vec<u8>) -> Result<Figure> {
    let name = plot.name();
    let fail = |reason: String| ReportError::Figure {
        name: name.to_string(),
        reason,
    };
    let mut svg = String::new();
    {
        let area = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        area.fill(&WHITE).map_err(|x| fail(x.to_string()))?;
        plot.draw(&area).map_err(fail)?;
        area.present().map_err(|x| fail(x.to_string()))?;
    }
    rgb.resize(SIZE.0 as usize * SIZE.1 as usize * 3, 0);
    {
        let area = BitMapBackend::with_buffer(rgb, SIZE).into_drawing_area();
        area.fill(&WHITE).map_err(|x| fail(x.to_string()))?;
        plot.draw(&area).map_err(fail)?;
        area.present().map_err(|x| fail(x.to_string()))?;
    }
    let png = encode_png(rgb).map_err(|e| fail(format!("PNG encoding: {e}")))?;
    for (path, bytes) in [
        (dir.join(format!("{name}.svg")), svg.as_bytes()),
        (dir.join(format!("{name}.png")), &png[..]),
    ] {
        std::fs::write(&path, bytes).map_err(|io| ReportError::Io { path, io })?;
    }
    Ok(Figure {
        name: name.to_string(),
        caption: plot.caption(),
        svg,
        png,
    })
}

/// The figure as PNG: the `Paeth` filter, then the png crate's `Fast`
/// compression (fdeflate, made for filtered image rows). Measured on the
/// paper-size report's nine figures: 5.3 ms and 392 KB in all, against
/// 13.1 ms and 365 KB for zlib's fastest level after `Sub`, and about 1 MB
/// for plotters' own PNG writer.
fn encode_png(rgb: &[u8]) -> std::result::Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, SIZE.0, SIZE.1);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Fast);
        encoder.set_filter(png::FilterType::Paeth);
        encoder.set_adaptive_filter(png::AdaptiveFilterType::NonAdaptive);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(rgb)?;
        writer.finish()?;
    }
    Ok(out)
}

/// Draws every figure the summary supports into `dir` (PNG and SVG) and returns them.
/// Figures whose data is absent (no scores, no replicate draws) are skipped and
/// listed in the second return value with the reason.
pub fn write_figures(s: &Summary, dir: &Path) -> Result<(Vec<Figure>, Vec<Skipped>)> {
    // plotters keeps its fonts in a process-wide registry; registering the same
    // embedded bytes again is harmless.
    register_font("sans-serif", FontStyle::Normal, font::figure_font()).map_err(|_| {
        ReportError::Figure {
            name: "font".into(),
            reason: "the embedded DejaVu Sans did not load".into(),
        }
    })?;
    type Job<'a> = Box<dyn Fn(&mut Vec<u8>) -> Result<Figure> + Send + Sync + 'a>;
    let mut jobs: Vec<Job<'_>> = vec![
        Box::new(|rgb| render(&RtrBars(s), dir, rgb)),
        Box::new(|rgb| render(&RecoveryCompute(s), dir, rgb)),
        Box::new(|rgb| render(&Forest(s), dir, rgb)),
        Box::new(|rgb| render(&StrataBars(s), dir, rgb)),
    ];
    let mut skipped = Vec::new();
    if s.auroc.as_ref().is_some_and(|a| a.early_window.is_some()) {
        jobs.push(Box::new(|rgb| render(&Roc(s), dir, rgb)));
        jobs.push(Box::new(|rgb| render(&AurocByFraction(s), dir, rgb)));
    } else {
        for n in ["roc", "auroc-fraction"] {
            skipped.push(Skipped::new(n, "no step-score table (--scores) was given"));
        }
    }
    if s.arms.get("B").is_some_and(|b| b.duty_cycle.is_some()) {
        jobs.push(Box::new(|rgb| render(&CostWedge(s), dir, rgb)));
    } else {
        skipped.push(Skipped::new(
            "cost-wedge",
            "needs B's steps and strong_steps in the cell table",
        ));
    }
    if matches!(
        s.robustness,
        aegis_analysis::summary::Robustness::Redrawn(_)
    ) {
        jobs.push(Box::new(|rgb| render(&Robustness(s), dir, rgb)));
    } else {
        skipped.push(Skipped::new(
            "robustness",
            "no cell carries more than one draw",
        ));
    }
    if s.trajectory_strip
        .as_ref()
        .is_some_and(|t| !t.episodes.is_empty())
    {
        jobs.push(Box::new(|rgb| render(&Strip(s), dir, rgb)));
    } else {
        skipped.push(Skipped::new(
            "trajectory-strip",
            "needs per-step traces (--traces), which a cell table does not carry",
        ));
    }
    if s.alpha_sweep.as_ref().is_some_and(|p| p.len() >= 2) {
        jobs.push(Box::new(|rgb| render(&AlphaSweep(s), dir, rgb)));
    } else {
        skipped.push(Skipped::new(
            "alpha-sweep",
            "needs B runs at several α (an `alpha` column in the cell table)",
        ));
    }
    if s.timing_budget
        .as_ref()
        .is_some_and(|t| t.points.len() >= 2)
    {
        jobs.push(Box::new(|rgb| render(&TimingAgainstBudget(s), dir, rgb)));
    } else {
        skipped.push(Skipped::new(
            "timing-budget",
            "needs C, D or the placebo run at several α (arms.sweep_controls with an α sweep)",
        ));
    }
    // Figures are independent: draw them on every core, keeping their order.
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(jobs.len())
        .max(1);
    let per_thread = jobs.len().div_ceil(threads);
    let figures: Vec<Result<Figure>> = std::thread::scope(|scope| {
        let handles: Vec<_> = jobs
            .chunks(per_thread)
            .map(|chunk| {
                scope.spawn(move || {
                    let mut rgb = Vec::new();
                    chunk.iter().map(|job| job(&mut rgb)).collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a figure thread panicked"))
            .collect()
    });
    Ok((figures.into_iter().collect::<Result<Vec<_>>>()?, skipped))
}
