//! Per-task forest plot of B's recovered-task rate, with the pooled estimate.

use super::*;

pub(super) struct Forest<'a>(pub(super) &'a Summary);

impl Plot for Forest<'_> {
    fn name(&self) -> &'static str {
        "forest"
    }
    fn caption(&self) -> String {
        let pooled = self.0.arms.get("B").and_then(|b| b.rtr);
        format!(
            "Per-task recovered-task rate of B (Wilson 95%), tasks from the top, with the pooled estimate over the \
             A-failing pool as a diamond; the dashed line marks that pooled RTR of B{}, so a task's distance from it \
             is its departure from the pooled rate.",
            pooled.map_or(String::new(), |r| format!(" ({r:.3})"))
        )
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
        // Row 0 (the bottom) is the pooled estimate; the first task is the top row.
        let names: Vec<String> = std::iter::once("pooled".to_string())
            .chain(names.into_iter().rev())
            .collect();
        let row = |k: usize| (tasks.len() - k) as f64;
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
            // A little beyond [0, 1], so markers at the ends and the 1.0 tick show whole.
            -0.03..1.03,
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
        // The reference: the pooled RTR of B, behind the rows.
        let b = self.0.arms.get("B");
        if let Some(rtr) = b.and_then(|b| b.rtr) {
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(rtr, -0.5), (rtr, rows - 0.5)],
                    6,
                    4,
                    GREY.stroke_width(2),
                ))
                .map_err(e)?;
        }
        for (k, t) in tasks.iter().enumerate() {
            let y = row(k);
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
