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
        let line: Vec<(f64, f64)> = points.iter().map(|p| (p.1, p.2)).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), BLUE.stroke_width(2)))
            .map_err(e)?;
        const R: i32 = 7;
        let cap = x_max * 0.006;
        // Reserve every marker, bar and segment before placing any label.
        let mut labels = Labeller::new(&chart, 14);
        for pair in line.windows(2) {
            labels.line(&chart, pair[0], pair[1]);
        }
        for (_, rho, rtr, ci, _) in &points {
            labels.marker(&chart, (*rho, *rtr), R);
            if let Some(ci) = ci {
                labels.bar(&chart, *rho, *ci, cap);
            }
        }
        for (i, (alpha, rho, rtr, ci, headline)) in points.iter().enumerate() {
            if let Some((lo, hi)) = ci {
                error_bar(&mut chart, *rho, *lo, *hi, cap)?;
            }
            let style = if *headline {
                BLUE.filled()
            } else {
                WHITE.filled()
            };
            chart
                .draw_series(std::iter::once(Circle::new((*rho, *rtr), R, style)))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (*rho, *rtr),
                    R,
                    BLUE.stroke_width(2),
                )))
                .map_err(e)?;
            // Neighbouring points sit close in ρ: alternate their labels above
            // and below the error bar.
            let sides = if i % 2 == 0 {
                [Side::N, Side::S, Side::E, Side::W]
            } else {
                [Side::S, Side::N, Side::E, Side::W]
            };
            labels.place(
                &mut chart,
                (*rho, *rtr),
                R,
                *ci,
                &format!("α = {alpha}"),
                &sides,
            )?;
        }
        Ok(())
    }
}
