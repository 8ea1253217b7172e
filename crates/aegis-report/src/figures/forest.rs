//! Per-task forest plot of B's recovered-task rate, with the pooled estimate.

use super::*;

pub(super) struct Forest<'a>(pub(super) &'a Summary);

impl Plot for Forest<'_> {
    fn name(&self) -> &'static str {
        "forest"
    }
    fn caption(&self) -> String {
        "Per-task recovered-task rate of B (Wilson 95%), with the pooled estimate as a diamond."
            .into()
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let tasks = &self.0.per_task;
        let rows = tasks.len() as f64 + 1.0;
        let names: Vec<String> = tasks
            .iter()
            .map(|t| format!("{} (n={})", t.task, t.n_a_fail))
            .collect();
        let names: Vec<String> = std::iter::once("pooled".to_string()).chain(names).collect();
        // Room for the longest task name (about 7 px per character at the tick font).
        let widest = names.iter().map(|l| l.chars().count()).max().unwrap_or(0) as u32;
        let mut chart = cartesian(
            area,
            "B's recovered-task rate by task",
            Layout {
                font: 22,
                margin: 14,
                x_label: 50,
                y_label: (widest * 7 + 16).clamp(110, 420),
            },
            0.0..1.0,
            -0.5..rows - 0.5,
        )?;
        chart
            .configure_mesh()
            .max_light_lines(0)
            .disable_y_mesh()
            .y_labels(names.len())
            .y_label_formatter(&|y: &f64| {
                let i = y.round();
                if (y - i).abs() > 1e-6 || i < 0.0 {
                    return String::new();
                }
                names.get(i as usize).cloned().unwrap_or_default()
            })
            .x_desc("RTR of B")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(e)?;
        for (k, t) in tasks.iter().enumerate() {
            let y = (k + 1) as f64;
            if let Some((lo, hi)) = pair(t.wilson) {
                let rtr = t.rtr;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(lo, y), (hi, y)],
                        BLACK.stroke_width(2),
                    )))
                    .map_err(e)?;
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(rtr - 0.008, y - 0.18), (rtr + 0.008, y + 0.18)],
                        BLUE.filled(),
                    )))
                    .map_err(e)?;
            }
        }
        let b = self.0.arms.get("B");
        if let (Some(rtr), Some((lo, hi))) =
            (b.and_then(|b| b.rtr), pair(b.and_then(|b| b.rtr_wilson)))
        {
            chart
                .draw_series(std::iter::once(Polygon::new(
                    vec![(lo, 0.0), (rtr, 0.3), (hi, 0.0), (rtr, -0.3)],
                    BLUE.filled(),
                )))
                .map_err(e)?;
        }
        Ok(())
    }
}
