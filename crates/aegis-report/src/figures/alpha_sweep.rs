//! The α sweep: B's overhead against recovery over the calibration level α.

use super::*;

pub(super) struct AlphaSweep<'a>(pub(super) &'a Summary);

impl Plot for AlphaSweep<'_> {
    fn name(&self) -> &'static str {
        "alpha-sweep"
    }
    fn caption(&self) -> String {
        let mut text = String::from(
            "Overhead against recovery over the calibration level α: B's recovered-task rate \
             (Wilson 95%) on the headline A-failing pool against its strong duty cycle, one \
             point per α in its own colour (descriptive; the headline α is filled).",
        );
        let silent: Vec<String> = self
            .0
            .alpha_sweep
            .iter()
            .flatten()
            .filter(|p| p.duty_cycle == Some(0.0))
            .map(|p| format!("α = {}", p.alpha))
            .collect();
        if !silent.is_empty() {
            // A split-conformal upper threshold at level α is finite only
            // when its bin holds at least ⌈(1 − α)/α⌉ calibration scores.
            let need: Vec<String> = self
                .0
                .alpha_sweep
                .iter()
                .flatten()
                .filter(|p| p.duty_cycle == Some(0.0))
                .map(|p| format!("{} at α = {}", (1.0 / p.alpha - 1.0 - 1e-9).ceil(), p.alpha))
                .collect();
            text.push_str(&format!(
                " {} never fired (duty cycle 0, drawn as ×): a split-conformal upper threshold is \
                 +∞ unless its bin holds at least ⌈(1 − α)/α⌉ calibration scores ({}), so with \
                 fewer the gate cannot fire.",
                silent.join(", "),
                need.join(", ")
            ));
        }
        text
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        // (α, duty cycle, RTR, Wilson interval, headline)
        type Point = (f64, f64, f64, Option<(f64, f64)>, bool);
        let points: Vec<Point> = self
            .0
            .alpha_sweep
            .iter()
            .flatten()
            .filter_map(|p| {
                Some((
                    p.alpha,
                    p.duty_cycle?,
                    p.rtr?,
                    pair(p.rtr_wilson),
                    p.headline,
                ))
            })
            .collect();
        let x_max = points.iter().map(|p| p.1).fold(0.05, f64::max) * 1.25;
        // Padded below 0 on both axes, so that a point at ρ = 0 or RTR = 0
        // sits inside the plot, not on an axis and its tick labels.
        let mut chart = cartesian(
            area,
            "α sweep: overhead vs recovery",
            STANDARD,
            -0.04 * x_max..x_max,
            -0.05..1.0,
        )?;
        plain_axes(&mut chart, "duty cycle ρ of B (overhead)", "RTR of B")?;
        let line: Vec<(f64, f64)> = points.iter().map(|p| (p.1, p.2)).collect();
        chart
            .draw_series(LineSeries::new(
                line,
                RGBColor(170, 170, 170).stroke_width(2),
            ))
            .map_err(e)?;
        const R: i32 = 7;
        let cap = x_max * 0.006;
        // Points close in ρ overlap: each α has its own colour, named in the
        // key, instead of a label beside it that could belong to a neighbour.
        for (i, (alpha, rho, rtr, ci, headline)) in points.iter().enumerate() {
            let colour = OKABE_ITO[i % OKABE_ITO.len()].to_rgba();
            if let Some((lo, hi)) = ci {
                coloured_bar(&mut chart, *rho, (*lo, *hi), cap, colour)?;
            }
            let silent = *rho == 0.0;
            let name = match (silent, headline) {
                (true, _) => format!("α = {alpha}: never fires"),
                (false, true) => format!("α = {alpha} (headline)"),
                (false, false) => format!("α = {alpha}"),
            };
            let at = (*rho, *rtr);
            if silent {
                chart
                    .draw_series(std::iter::once(Cross::new(at, R, colour.stroke_width(3))))
                    .map_err(e)?
                    .label(name)
                    .legend(move |(x, y)| Cross::new((x + 10, y), R, colour.stroke_width(3)));
                continue;
            }
            let fill = if *headline {
                colour.filled()
            } else {
                WHITE.filled()
            };
            chart
                .draw_series([
                    Circle::new(at, R, fill),
                    Circle::new(at, R, colour.stroke_width(2)),
                ])
                .map_err(e)?
                .label(name)
                .legend(move |(x, y)| {
                    EmptyElement::at((x + 10, y))
                        + Circle::new((0, 0), R, fill)
                        + Circle::new((0, 0), R, colour.stroke_width(2))
                });
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        Ok(())
    }
}

/// Okabe and Ito's colour-blind-safe palette (without its yellow, too pale on white).
const OKABE_ITO: [RGBColor; 6] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
];

/// A vertical error bar with caps, in `colour`.
fn coloured_bar<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian>,
    x: f64,
    (lo, hi): (f64, f64),
    cap: f64,
    colour: RGBAColor,
) -> std::result::Result<(), String> {
    let style = colour.stroke_width(2);
    chart
        .draw_series([
            PathElement::new(vec![(x, lo), (x, hi)], style),
            PathElement::new(vec![(x - cap, lo), (x + cap, lo)], style),
            PathElement::new(vec![(x - cap, hi), (x + cap, hi)], style),
        ])
        .map_err(e)?;
    Ok(())
}
