//! Timing against budget: the recovery of B, its controls and the placebo at
//! each α (left), and B's timing advantage over each control with its
//! interval (right), both against B's duty cycle.

use aegis_analysis::summary::{TimingBudget, TimingPoint};

use super::*;

pub(super) struct TimingAgainstBudget<'a>(pub(super) &'a Summary);

/// (arm or contrast, legend label, colour, dashed)
const ARMS: [(&str, &str, RGBColor, bool); 4] = [
    ("B", "B targeted", BLUE, false),
    ("C", "C blind", ORANGE, false),
    ("D", "D random", GREEN, false),
    ("placebo", "placebo", GREY, true),
];
const CONTRASTS: [(&str, &str, RGBColor, bool); 4] = [
    ("B>D", "B − D", GREEN, false),
    ("B>C", "B − C", ORANGE, false),
    ("placebo>D", "placebo − D", GREEN, true),
    ("placebo>C", "placebo − C", ORANGE, true),
];

impl TimingAgainstBudget<'_> {
    fn block(&self) -> &TimingBudget {
        self.0
            .timing_budget
            .as_ref()
            .expect("drawn only with a timing_budget block")
    }
}

/// `(ρ_B, value)` of every point where both are known, in ρ order.
fn series(points: &[TimingPoint], value: impl Fn(&TimingPoint) -> Option<f64>) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = points
        .iter()
        .filter_map(|p| Some((p.b_duty_cycle?, value(p)?)))
        .collect();
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

impl Plot for TimingAgainstBudget<'_> {
    fn name(&self) -> &'static str {
        "timing-budget"
    }
    fn caption(&self) -> String {
        let t = self.block();
        format!(
            "Timing against budget. Left: the recovered-task rate on the headline A-failing pool \
             of B, of C and D matched to that α's B, and of the placebo (B's gate on another \
             cell's scores, dashed), against B's duty cycle ρ_B at each α; the square is \
             always-strong, the ceiling. Right: the timing advantage, RTR of B (or of the \
             placebo, dashed) minus the control's, with its paired bootstrap 95% interval; filled \
             points are the headline α (confirmatory), hollow ones exploratory. {}",
            t.takeaway
        )
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let t = self.block();
        let points = &t.points;
        // The left panel reaches always-strong's duty cycle; the right one only
        // B's, so that the swept levels are not squeezed into a corner.
        let b_max = points
            .iter()
            .filter_map(|p| p.b_duty_cycle)
            .fold(0.05, f64::max)
            * 1.12;
        let x_max = t
            .always_strong
            .as_ref()
            .and_then(|a| a.duty_cycle)
            .unwrap_or(0.0)
            .max(b_max)
            * 1.05;
        let panels = area.split_evenly((1, 2));
        let small = || Layout {
            font: 18,
            margin: 12,
            x_label: 45,
            y_label: 55,
        };
        // Left: each arm's RTR.
        let mut left = cartesian(
            &panels[0],
            "recovery against budget",
            small(),
            -0.03 * x_max..x_max,
            -0.05..1.05,
        )?;
        plain_axes(&mut left, "duty cycle ρ_B of B", "RTR")?;
        for (arm, label, colour, dashed) in ARMS {
            let line = series(points, |p| p.rtr.get(arm).copied().flatten());
            if line.is_empty() {
                continue;
            }
            draw_line(&mut left, &line, colour, dashed, label)?;
            left.draw_series(line.iter().map(|&at| Circle::new(at, 4, colour.filled())))
                .map_err(e)?;
        }
        if let Some((rho, rtr)) = t
            .always_strong
            .as_ref()
            .and_then(|a| Some((a.duty_cycle?, a.rtr?)))
        {
            left.draw_series(std::iter::once(
                EmptyElement::at((rho, rtr)) + Rectangle::new([(-6, -6), (6, 6)], BLACK.filled()),
            ))
            .map_err(e)?
            .label("always-strong")
            .legend(|(x, y)| Rectangle::new([(x + 5, y - 5), (x + 15, y + 5)], BLACK.filled()));
        }
        legend(&mut left, SeriesLabelPosition::UpperLeft)?;

        // Right: the advantages with their intervals.
        let (mut lo, mut hi) = (-0.1f64, 0.1f64);
        for p in points {
            for c in &p.contrasts {
                if let Some([a, b]) = c.ci {
                    (lo, hi) = (lo.min(a), hi.max(b));
                }
            }
        }
        let pad = 0.08 * (hi - lo);
        let mut right = cartesian(
            &panels[1],
            "timing advantage",
            small(),
            -0.04 * b_max..b_max,
            (lo - pad)..(hi + pad),
        )?;
        right
            .configure_mesh()
            .max_light_lines(0)
            .x_desc("duty cycle ρ_B of B")
            .y_desc("RTR difference")
            .label_style(("sans-serif", 14))
            // No "-0.0" tick: a negative zero prints as zero.
            .y_label_formatter(&|v: &f64| format!("{:.2}", if v.abs() < 1e-9 { 0.0 } else { *v }))
            .draw()
            .map_err(e)?;
        right
            .draw_series(std::iter::once(PathElement::new(
                vec![(-0.04 * b_max, 0.0), (b_max, 0.0)],
                BLACK.stroke_width(1),
            )))
            .map_err(e)?;
        // The pairs of one α share a ρ: offset each contrast a little so that
        // their bars do not cover each other.
        let step = 0.008 * b_max;
        for (k, (name, label, colour, dashed)) in CONTRASTS.into_iter().enumerate() {
            let shift = (k as f64 - 1.5) * step;
            let mut line = Vec::new();
            for p in points {
                let (Some(rho), Some(c)) =
                    (p.b_duty_cycle, p.contrasts.iter().find(|c| c.name == name))
                else {
                    continue;
                };
                let Some(diff) = c.diff else { continue };
                let x = rho + shift;
                if let Some([a, b]) = c.ci {
                    let style = colour.mix(if dashed { 0.5 } else { 0.9 }).stroke_width(2);
                    right
                        .draw_series(std::iter::once(PathElement::new(
                            vec![(x, a), (x, b)],
                            style,
                        )))
                        .map_err(e)?;
                }
                let fill = if p.headline {
                    colour.filled()
                } else {
                    WHITE.filled()
                };
                right
                    .draw_series([
                        Circle::new((x, diff), 5, fill),
                        Circle::new((x, diff), 5, colour.stroke_width(2)),
                    ])
                    .map_err(e)?;
                line.push((x, diff));
            }
            if !line.is_empty() {
                draw_line(&mut right, &line, colour, dashed, label)?;
            }
        }
        legend(&mut right, SeriesLabelPosition::UpperRight)?;
        Ok(())
    }
}

/// A labelled line through `points`, dashed (as short segments) when asked.
fn draw_line<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian>,
    points: &[(f64, f64)],
    colour: RGBColor,
    dashed: bool,
    label: &str,
) -> std::result::Result<(), String> {
    let style = colour.stroke_width(2);
    if dashed {
        chart
            .draw_series(DashedLineSeries::new(points.iter().copied(), 6, 4, style))
            .map_err(e)?
            .label(label)
            .legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (8, 0)], style)
                    + PathElement::new(vec![(12, 0), (20, 0)], style)
            });
    } else {
        chart
            .draw_series(LineSeries::new(points.iter().copied(), style))
            .map_err(e)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    Ok(())
}
