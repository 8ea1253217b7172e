//! The cost wedge: compute per step by source, per arm.

use super::*;

pub(super) struct CostWedge<'a>(pub(super) &'a Summary);

impl Plot for CostWedge<'_> {
    fn name(&self) -> &'static str {
        "cost-wedge"
    }
    fn caption(&self) -> String {
        let c = &self.0.settings.costs;
        format!(
            "Compute per action chunk, in compute units: one unit is one billion policy parameters run once, so a \
             chunk costs its policy's parameter count in billions (here C_w = {}, C_s = {}, C_probe = {}; the \
             defaults are SmolVLA 0.45 and π0.5 4.14, a probe read free). Always-strong pays C_s on every chunk; \
             AEGIS pays C_w + C_probe on every chunk plus C_s on the strong fraction ρ. A schematic from parameter \
             counts, not wall-clock; bands of zero cost are left out.",
            c.weak, c.strong, c.probe
        )
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let costs = &self.0.settings.costs;
        let (cw, cp, cs) = (costs.weak, costs.probe, costs.strong);
        let rho = self
            .0
            .arms
            .get("B")
            .and_then(|b| b.duty_cycle)
            .ok_or("B's duty cycle is unknown")?;
        let top = cs.max(cw + cp + rho * cs) * 1.15;
        let mut chart = cartesian(
            area,
            format!("Cost per chunk (ρ = {rho:.3})"),
            STANDARD,
            -0.5..1.5,
            0.0..top,
        )?;
        let names = ["always strong", "AEGIS (B)"];
        chart
            .configure_mesh()
            .max_light_lines(0)
            .disable_x_mesh()
            .x_labels(2)
            .x_label_formatter(&|x: &f64| {
                names
                    .get(x.round() as usize)
                    .map(|s| s.to_string())
                    .unwrap_or_default()
            })
            .y_desc("compute units per chunk (1 unit = 10⁹ parameters)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(-0.3, 0.0), (0.3, cs)],
                GREEN.filled(),
            )))
            .map_err(e)?;
        let segments = [
            // Plain words: the legend's font draws no subscripts, so `C_w` would print literally.
            (cw, BLUE, "weak policy, every chunk"),
            (cp, ORANGE, "probe read, every chunk"),
            (rho * cs, GREEN, "strong policy, share ρ of chunks"),
        ];
        let mut base = 0.0;
        // A band of zero cost (the probe, by default) is neither drawn nor listed.
        for (height, colour, label) in segments.into_iter().filter(|s| s.0 > 0.0) {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(0.7, base), (1.3, base + height)],
                    colour.filled(),
                )))
                .map_err(e)?
                .label(label)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.filled())
                });
            base += height;
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        Ok(())
    }
}
