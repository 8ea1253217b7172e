//! Replicate robustness: the contrasts over redraws.

use aegis_analysis::summary::{RobustContrast, Robustness as Replicates};

use super::*;

pub(super) struct Robustness<'a>(pub(super) &'a Summary);

impl Robustness<'_> {
    /// Redraws configured and cells whose arms carry different draw indices.
    fn counts(&self) -> (u64, u64) {
        match &self.0.robustness {
            Replicates::Redrawn(r) => (r.redraws, r.unaligned_cells),
            Replicates::NoReplicates(r) => (r.redraws, r.unaligned_cells),
        }
    }

    /// Each primary gap's distribution, by contrast (none when nothing was redrawn).
    fn contrasts(&self) -> Vec<(&String, &RobustContrast)> {
        match &self.0.robustness {
            Replicates::Redrawn(r) => r.contrasts.iter().collect(),
            Replicates::NoReplicates(_) => Vec::new(),
        }
    }
}

impl Plot for Robustness<'_> {
    fn name(&self) -> &'static str {
        "robustness"
    }
    fn caption(&self) -> String {
        let (redraws, unaligned) = self.counts();
        let pairing = match unaligned {
            0 => " The draw index is shared by every arm of a cell, so the CRN pairing holds.".to_string(),
            n => format!(
                " The draw index is shared by every arm of a cell, except on {n} cell(s) whose arms carry different draw indices: \
                 those are picked independently per arm, without the CRN pairing."
            ),
        };
        format!(
            "Replicate robustness: the distribution of each primary RTR gap over {} redraws of one available draw per cell.{pairing}",
            redraws
        )
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let contrasts = self.contrasts();
        let panels = area.split_evenly((1, contrasts.len().max(1)));
        for ((name, c), panel) in contrasts.iter().zip(panels.iter()) {
            let h = &c.histogram;
            let (lo, width) = (h.lo, h.width);
            let counts: Vec<f64> = h.counts.iter().map(|&n| n as f64).collect();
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
