//! B's RTR difference over each control within each difficulty stratum.

use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::*;

pub(super) struct StrataBars<'a>(pub(super) &'a Summary);

impl Plot for StrataBars<'_> {
    fn name(&self) -> &'static str {
        "strata"
    }
    fn caption(&self) -> String {
        "RTR difference of B over each control within each difficulty stratum. Filled bars meet the discordant-pair \
         floor and carry paired-bootstrap 95% intervals; hollow bars miss it, so the analysis gives them no interval, \
         only the exact test (its mid-P is printed above the bar; not a within-stratum confirmation)."
            .into()
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let strata = ["easy", "medium", "hard"];
        let contrasts = |st: &str| {
            self.0
                .strata
                .get(st)
                .into_iter()
                .flat_map(|s| s.primary.iter())
        };
        // The y range covers every drawn bar and interval and [0, 1]; it goes
        // below 0 only for negative data.
        let (mut y_lo, mut y_hi) = (0.0f64, 1.0f64);
        // How high each stratum's data reaches, to put the legend over the
        // lower of the first and the last.
        let mut reach = [0.0f64; 3];
        for (si, st) in strata.iter().enumerate() {
            for c in contrasts(st) {
                for v in [c.diff, c.ci.map(|ci| ci[0]), c.ci.map(|ci| ci[1])]
                    .into_iter()
                    .flatten()
                {
                    if v < 0.0 {
                        y_lo = y_lo.min(v - 0.05);
                    }
                    y_hi = y_hi.max(v + 0.05);
                    reach[si] = reach[si].max(v);
                }
                // Room for the mid-P printed beyond a bar without an interval.
                if let (Some(d), None) = (c.diff, c.ci) {
                    y_lo = y_lo.min(if d < 0.0 { d - 0.12 } else { 0.0 });
                    y_hi = y_hi.max(d + 0.12);
                    reach[si] = reach[si].max(d + 0.1);
                }
            }
        }
        let mut chart = cartesian(
            area,
            "Within-stratum RTR differences",
            STANDARD,
            -0.5..2.5,
            y_lo..y_hi,
        )?;
        chart
            .configure_mesh()
            .max_light_lines(0)
            .disable_x_mesh()
            .x_labels(3)
            .x_label_formatter(&|x: &f64| {
                strata
                    .get(x.round() as usize)
                    .map(|s| s.to_string())
                    .unwrap_or_default()
            })
            .y_label_formatter(&|y: &f64| format!("{:.1}", if y.abs() < 1e-9 { 0.0 } else { *y }))
            .y_desc("RTR difference (B − other)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(-0.5, 0.0), (2.5, 0.0)],
                GREY,
            )))
            .map_err(e)?;
        let names = ["B>A", "B>C", "B>D"];
        let colours = [BLUE, GREEN, ORANGE];
        let slot = |name: &str| names.iter().position(|n| *n == name);
        // Which bar styles each contrast uses: [filled, hollow].
        let mut styles = [[false; 2]; 3];
        for (si, st) in strata.iter().enumerate() {
            for c in contrasts(st) {
                let (Some(diff), Some(ci)) = (c.diff, slot(&c.name)) else {
                    continue;
                };
                styles[ci][usize::from(!c.floor_met)] = true;
                let x = si as f64 - 0.25 + 0.25 * ci as f64;
                let colour = colours[ci];
                let style = if c.floor_met {
                    colour.filled()
                } else {
                    colour.stroke_width(2)
                };
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x - 0.1, 0.0), (x + 0.1, diff)],
                        style,
                    )))
                    .map_err(e)?;
                if let Some((lo, hi)) = pair(c.ci) {
                    error_bar(&mut chart, x, lo, hi, 0.04)?;
                } else if !c.floor_met {
                    // No interval below the floor: print the exact test's mid-P
                    // beyond the bar's end instead, on two short lines.
                    let (vpos, dy) = if diff < 0.0 {
                        (VPos::Top, [16, 3])
                    } else {
                        (VPos::Bottom, [-16, -3])
                    };
                    let font = ("sans-serif", 12)
                        .into_font()
                        .color(&BLACK)
                        .pos(Pos::new(HPos::Center, vpos));
                    chart
                        .draw_series(std::iter::once(
                            EmptyElement::at((x, diff))
                                + Text::new("mid-P".to_string(), (0, dy[0]), font.clone())
                                + Text::new(p_text(c.mid_p), (0, dy[1]), font),
                        ))
                        .map_err(e)?;
                }
            }
        }
        // Legend swatches drawn as the bars are: each contrast's colour filled,
        // hollow or both (side by side), then what filled and hollow mean.
        let swatch = |colour: RGBColor, filled: bool, hollow: bool| {
            move |(x, y): (i32, i32)| {
                let (full, line) = (colour.filled(), colour.stroke_width(2));
                let whole = [(0, -5), (15, 5)];
                let (left, right, a, b) = match (filled, hollow) {
                    (true, true) => ([(0, -5), (6, 5)], [(9, -5), (15, 5)], full, line),
                    (true, false) => (whole, whole, full, full),
                    _ => (whole, whole, line, line),
                };
                EmptyElement::at((x, y)) + Rectangle::new(left, a) + Rectangle::new(right, b)
            }
        };
        let mut keys: Vec<(String, RGBColor, bool, bool)> = names
            .iter()
            .zip(colours)
            .zip(styles)
            .filter(|(_, [filled, hollow])| *filled || *hollow)
            .map(|((name, colour), [filled, hollow])| (name.to_string(), colour, filled, hollow))
            .collect();
        if styles.iter().any(|s| s[0]) {
            keys.push((
                "floor met: paired-bootstrap 95% CI".into(),
                GREY,
                true,
                false,
            ));
        }
        if styles.iter().any(|s| s[1]) {
            keys.push((
                "below the floor: no CI, exact mid-P".into(),
                GREY,
                false,
                true,
            ));
        }
        for (label, colour, filled, hollow) in keys {
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
                .map_err(e)?
                .label(label)
                .legend(swatch(colour, filled, hollow));
        }
        let corner = if reach[0] <= reach[2] {
            SeriesLabelPosition::UpperLeft
        } else {
            SeriesLabelPosition::UpperRight
        };
        legend(&mut chart, corner)?;
        Ok(())
    }
}

/// A p-value to three places, with the smallest as `< 0.001`.
fn p_text(p: f64) -> String {
    if p < 0.001 {
        "< 0.001".into()
    } else {
        format!("{p:.3}")
    }
}
