//! What every figure shares: the embedded font, the page size and palette, the
//! signal colours, the Cartesian frame with its margins, the legend, the error
//! bar and the point labeller.

use aegis_analysis::summary::{Auroc, Bounds};

use super::*;

pub(super) const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
pub(super) const SIZE: (u32, u32) = (900, 520);
pub(super) const BLUE: RGBColor = RGBColor(49, 99, 166);
pub(super) const GREEN: RGBColor = RGBColor(46, 139, 87);
pub(super) const GREY: RGBColor = RGBColor(130, 130, 130);
pub(super) const RED: RGBColor = RGBColor(190, 60, 50);
pub(super) const ORANGE: RGBColor = RGBColor(220, 140, 40);
pub(super) const PURPLE: RGBColor = RGBColor(120, 80, 160);
pub(super) const BROWN: RGBColor = RGBColor(140, 90, 50);

/// The colour of a score signal, the same in every figure that draws signals
/// (`roc`, `auroc-fraction`): the primary signal blue, the others, in name
/// order, orange, green, red, purple, brown (so `chunk_delta`, `mad_k` and
/// `stac_var` are orange, green and red).
pub(super) fn signal_colour(auroc: &Auroc, name: &str) -> RGBColor {
    const OTHERS: [RGBColor; 5] = [ORANGE, GREEN, RED, PURPLE, BROWN];
    if name == auroc.signal {
        return BLUE;
    }
    let rank = auroc
        .signals
        .keys()
        .filter(|n| **n != auroc.signal)
        .position(|n| n == name)
        .unwrap_or(0);
    OTHERS[rank % OTHERS.len()]
}

/// A tick label that prints whole numbers without a decimal point (`50`, not `50.0`).
pub(super) fn tick(v: &f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", *v as i64)
    } else {
        format!("{v}")
    }
}

pub(super) fn e<E: std::fmt::Display>(err: E) -> String {
    err.to_string()
}

/// An interval of the summary as plotters' `(lo, hi)`.
pub(super) fn pair(v: Option<Bounds>) -> Option<(f64, f64)> {
    v.map(|[lo, hi]| (lo, hi))
}

pub(super) fn arm_label(arm: &str) -> String {
    match arm {
        "A" => "A weak".into(),
        "B" => "B targeted".into(),
        "C" => "C blind".into(),
        "D" => "D random".into(),
        other => other.replace('_', " "),
    }
}

/// Title size and label areas of one chart.
pub(super) struct Layout {
    pub(super) font: u32,
    pub(super) margin: u32,
    pub(super) x_label: u32,
    pub(super) y_label: u32,
}

/// The standard chart frame.
pub(super) const STANDARD: Layout = Layout {
    font: 22,
    margin: 14,
    x_label: 50,
    y_label: 60,
};

pub(super) type Cartesian =
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>;

/// A titled chart over `x × y`.
pub(super) fn cartesian<'a, DB: DrawingBackend, T: AsRef<str>>(
    area: &'a DrawingArea<DB, Shift>,
    title: T,
    layout: Layout,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> std::result::Result<ChartContext<'a, DB, Cartesian>, String> {
    ChartBuilder::on(area)
        .caption(title.as_ref(), ("sans-serif", layout.font))
        .margin(layout.margin)
        .x_label_area_size(layout.x_label)
        .y_label_area_size(layout.y_label)
        .build_cartesian_2d(x, y)
        .map_err(e)
}

/// The axes of a chart with plain numeric ticks on both axes: titles, no
/// minor grid, 14-point tick labels.
pub(super) fn plain_axes<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian>,
    x_desc: &str,
    y_desc: &str,
) -> std::result::Result<(), String> {
    chart
        .configure_mesh()
        .max_light_lines(0)
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(e)
}

/// The legend box every chart with labelled series uses.
pub(super) fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    position: SeriesLabelPosition,
) -> std::result::Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(e)
}

/// Draws a vertical error bar with caps.
pub(super) fn error_bar<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    x: f64,
    lo: f64,
    hi: f64,
    cap: f64,
) -> std::result::Result<(), String> {
    let style = BLACK.stroke_width(2);
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(x, lo), (x, hi)],
            style,
        )))
        .map_err(e)?;
    for y in [lo, hi] {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x - cap, y), (x + cap, y)],
                style,
            )))
            .map_err(e)?;
    }
    Ok(())
}
