//! Replicate robustness: the contrasts over redraws.

use super::*;

pub(super) struct Robustness<'a>(pub(super) &'a Value);

impl Plot for Robustness<'_> {
    fn name(&self) -> &'static str {
        "robustness"
    }
    fn caption(&self) -> String {
        let r = &self.0["robustness"];
        let pairing = match r["unaligned_cells"].as_u64() {
            Some(0) => " The draw index is shared by every arm of a cell, so the CRN pairing holds.".to_string(),
            Some(n) => format!(
                " The draw index is shared by every arm of a cell, except on {n} cell(s) whose arms carry different draw indices: \
                 those are picked independently per arm, without the CRN pairing."
            ),
            None => String::new(),
        };
        format!(
            "Replicate robustness: the distribution of each primary RTR gap over {} redraws of one available draw per cell.{pairing}",
            r["redraws"]
        )
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let contrasts: Vec<(&String, &Value)> = self.0["robustness"]["contrasts"]
            .as_object()
            .into_iter()
            .flatten()
            .collect();
        let panels = area.split_evenly((1, contrasts.len().max(1)));
        for ((name, c), panel) in contrasts.iter().zip(panels.iter()) {
            let h = &c["histogram"];
            let (lo, width) = (f(&h["lo"]).unwrap_or(0.0), f(&h["width"]).unwrap_or(1.0));
            let counts: Vec<f64> = h["counts"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_f64)
                .collect();
            let top = counts.iter().cloned().fold(1.0, f64::max) * 1.1;
            let hi = lo + width * counts.len() as f64;
            let mut chart = cartesian(
                panel,
                name.as_str(),
                Layout {
                    font: 18,
                    margin: 10,
                    x_label: 40,
                    y_label: 55,
                },
                lo.min(0.0)..hi.max(0.0) + 1e-9,
                0.0..top,
            )?;
            chart
                .configure_mesh()
                .max_light_lines(0)
                .x_desc("RTR gap")
                .y_desc("redraws")
                .x_labels(4)
                // Counts: whole numbers, which also keeps the labels clear of
                // the axis title.
                .y_label_formatter(&|y: &f64| format!("{y:.0}"))
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(e)?;
            chart
                .draw_series(counts.iter().enumerate().map(|(i, n)| {
                    let x0 = lo + width * i as f64;
                    Rectangle::new([(x0, 0.0), (x0 + width, *n)], BLUE.mix(0.7).filled())
                }))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(0.0, 0.0), (0.0, top)],
                    RED.stroke_width(2),
                )))
                .map_err(e)?;
        }
        Ok(())
    }
}
