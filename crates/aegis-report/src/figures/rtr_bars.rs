//! RTR by arm, with bootstrap intervals.

use super::*;

pub(super) struct RtrBars<'a>(pub(super) &'a Summary);

impl Plot for RtrBars<'_> {
    fn name(&self) -> &'static str {
        "rtr-bars"
    }
    fn caption(&self) -> String {
        format!(
            "Recovered-task rate per arm on the {} cells where weak-only A failed (bars), with Wilson 95% intervals.",
            self.0.n_a_fail
        )
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        // (arm, RTR, Wilson interval)
        type Bar = (String, f64, Option<(f64, f64)>);
        let arms: Vec<Bar> = self
            .0
            .arms
            .iter()
            .filter_map(|(k, a)| Some((k.clone(), a.rtr?, pair(a.rtr_wilson))))
            .collect();
        let n = arms.len().max(1) as f64;
        let mut chart = cartesian(
            area,
            "Recovered-task rate on the A-failing pool",
            STANDARD,
            -0.5..n - 0.5,
            0.0..1.0,
        )?;
        let labels: Vec<String> = arms.iter().map(|(a, _, _)| arm_label(a)).collect();
        chart
            .configure_mesh()
            .max_light_lines(0)
            .disable_x_mesh()
            .x_labels(arms.len())
            .x_label_formatter(&|x: &f64| {
                labels.get(x.round() as usize).cloned().unwrap_or_default()
            })
            .y_desc("RTR = P(arm succeeds | A fails)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        for (i, (arm, rtr, ci)) in arms.iter().enumerate() {
            let x = i as f64;
            let colour = if arm == "B" { BLUE } else { GREY };
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.32, 0.0), (x + 0.32, *rtr)],
                    colour.filled(),
                )))
                .map_err(e)?;
            if let Some((lo, hi)) = ci {
                error_bar(&mut chart, x, *lo, *hi, 0.1)?;
            }
        }
        Ok(())
    }
}
