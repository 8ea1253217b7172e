//! The α sweep: B's overhead against recovery over the calibration level α.

use super::*;

pub(super) struct AlphaSweep<'a>(pub(super) &'a Summary);

impl Plot for AlphaSweep<'_> {
    fn name(&self) -> &'static str {
        "alpha-sweep"
    }
    fn caption(&self) -> String {
        "Overhead against recovery over the calibration level α: B's recovered-task rate (Wilson 95%) on the headline \
         A-failing pool against its strong duty cycle, one point per α (descriptive; the headline α is filled)."
            .into()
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
        let mut chart = cartesian(
            area,
            "α sweep: overhead vs recovery",
            STANDARD,
            0.0..x_max,
            0.0..1.0,
        )?;
        plain_axes(&mut chart, "duty cycle ρ of B (overhead)", "RTR of B")?;
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p.1, p.2)),
                BLUE.stroke_width(2),
            ))
            .map_err(e)?;
        for (alpha, rho, rtr, ci, headline) in &points {
            if let Some((lo, hi)) = ci {
                error_bar(&mut chart, *rho, *lo, *hi, x_max * 0.006)?;
            }
            let style = if *headline {
                BLUE.filled()
            } else {
                WHITE.filled()
            };
            chart
                .draw_series(std::iter::once(Circle::new((*rho, *rtr), 7, style)))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (*rho, *rtr),
                    7,
                    BLUE.stroke_width(2),
                )))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("α = {alpha}"),
                    (*rho + x_max * 0.02, *rtr - 0.07),
                    ("sans-serif", 14),
                )))
                .map_err(e)?;
        }
        Ok(())
    }
}
