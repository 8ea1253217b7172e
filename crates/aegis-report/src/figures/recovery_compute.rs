//! Recovery against compute: each arm's recovered-task rate against its strong duty cycle.

use super::*;

pub(super) struct RecoveryCompute<'a>(pub(super) &'a Summary);

impl Plot for RecoveryCompute<'_> {
    fn name(&self) -> &'static str {
        "recovery-compute"
    }
    fn caption(&self) -> String {
        "Recovery against compute: each arm's recovered-task rate (Wilson 95%) against its step-weighted strong duty cycle ρ."
            .into()
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let mut chart = cartesian(
            area,
            "Recovery vs strong-policy compute",
            STANDARD,
            -0.02..1.02,
            0.0..1.0,
        )?;
        plain_axes(
            &mut chart,
            "duty cycle ρ (strong steps / executed steps)",
            "RTR",
        )?;
        let mut placed: Vec<(f64, f64)> = Vec::new();
        for (arm, a) in &self.0.arms {
            let (Some(rho), Some(rtr)) = (a.duty_cycle, a.rtr) else {
                continue;
            };
            // Stack labels of points that sit on top of each other; keep the
            // rightmost labels inside the plot.
            let crowd = placed
                .iter()
                .filter(|(x, y)| (x - rho).abs() < 0.05 && (y - rtr).abs() < 0.04)
                .count();
            placed.push((rho, rtr));
            let label_x = if rho > 0.8 { rho - 0.16 } else { rho + 0.015 };
            let label_y = rtr + 0.03 + 0.045 * crowd as f64;
            if let Some((lo, hi)) = pair(a.rtr_wilson) {
                error_bar(&mut chart, rho, lo, hi, 0.008)?;
            }
            let colour = if arm == "B" { BLUE } else { GREY };
            chart
                .draw_series(std::iter::once(Circle::new((rho, rtr), 7, colour.filled())))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    arm_label(arm),
                    (label_x, label_y),
                    ("sans-serif", 15),
                )))
                .map_err(e)?;
        }
        Ok(())
    }
}
