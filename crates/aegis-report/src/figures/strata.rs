//! B's RTR difference over each control within each difficulty stratum.

use super::*;

pub(super) struct StrataBars<'a>(pub(super) &'a Summary);

impl Plot for StrataBars<'_> {
    fn name(&self) -> &'static str {
        "strata"
    }
    fn caption(&self) -> String {
        "RTR difference of B over each control within each difficulty stratum, with paired-bootstrap 95% intervals; \
         hollow bars miss the discordant-pair floor (exact / mid-P only, not a confirmation)."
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
        // The y range covers every drawn bar and interval, at least [−0.5, 1].
        let (mut y_lo, mut y_hi) = (-0.5f64, 1.0f64);
        for st in strata {
            for c in contrasts(st) {
                for v in [c.diff, c.ci.map(|ci| ci[0]), c.ci.map(|ci| ci[1])]
                    .into_iter()
                    .flatten()
                {
                    y_lo = y_lo.min(v - 0.05);
                    y_hi = y_hi.max(v + 0.05);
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
        let colours = [BLUE, GREEN, ORANGE];
        let slot = |name: &str| ["B>A", "B>C", "B>D"].iter().position(|n| *n == name);
        for (si, st) in strata.iter().enumerate() {
            for c in contrasts(st) {
                let (Some(diff), Some(ci)) = (c.diff, slot(&c.name)) else {
                    continue;
                };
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
                }
            }
        }
        for (ci, name) in ["B>A", "B>C", "B>D"].iter().enumerate() {
            let colour = colours[ci];
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [
                        (1.75 + 0.0, 0.95 - 0.08 * ci as f64),
                        (1.85, 0.91 - 0.08 * ci as f64),
                    ],
                    colour.filled(),
                )))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    name.to_string(),
                    (1.9, 0.96 - 0.08 * ci as f64),
                    ("sans-serif", 14),
                )))
                .map_err(e)?;
        }
        Ok(())
    }
}
