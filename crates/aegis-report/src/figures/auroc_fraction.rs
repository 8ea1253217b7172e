//! Early-warning AUROC by trajectory fraction.

use super::*;

pub(super) struct AurocByFraction<'a>(pub(super) &'a Summary);

impl Plot for AurocByFraction<'_> {
    fn name(&self) -> &'static str {
        "auroc-fraction"
    }
    fn caption(&self) -> String {
        "AUROC as a function of the read fraction (episode score = mean of its steps with t ≤ fT), per signal, with the \
         task-cluster bootstrap 95% band; the dashed line marks the pre-registered early window 0.3."
            .into()
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let mut chart = cartesian(
            area,
            "AUROC vs read fraction",
            STANDARD,
            0.05..1.05,
            0.0..1.0,
        )?;
        plain_axes(&mut chart, "read fraction f (steps with t ≤ fT)", "AUROC")?;
        chart
            .draw_series(LineSeries::new(vec![(0.05, 0.5), (1.05, 0.5)], GREY))
            .map_err(e)?;
        chart
            .draw_series(DashedLineSeries::new(
                vec![(0.3, 0.0), (0.3, 1.0)],
                6,
                4,
                GREY.stroke_width(2),
            ))
            .map_err(e)?;
        let auroc = self.0.auroc.as_ref();
        for (name, sig) in auroc.into_iter().flat_map(|a| &a.signals) {
            let colour = auroc.map_or(BLUE, |a| signal_colour(a, name));
            let rows = &sig.by_fraction;
            let band: Vec<(f64, f64, f64)> = rows
                .iter()
                .filter_map(|r| {
                    let (lo, hi) = pair(r.cluster_ci)?;
                    Some((r.fraction, lo, hi))
                })
                .collect();
            if !band.is_empty() {
                let mut poly: Vec<(f64, f64)> = band.iter().map(|(x, lo, _)| (*x, *lo)).collect();
                poly.extend(band.iter().rev().map(|(x, _, hi)| (*x, *hi)));
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        poly,
                        colour.mix(0.2).filled(),
                    )))
                    .map_err(e)?;
            }
            let line: Vec<(f64, f64)> = rows
                .iter()
                .filter_map(|r| Some((r.fraction, r.auroc?)))
                .collect();
            chart
                .draw_series(LineSeries::new(line.clone(), colour.stroke_width(3)))
                .map_err(e)?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                });
            chart
                .draw_series(line.iter().map(|p| Circle::new(*p, 4, colour.filled())))
                .map_err(e)?;
        }
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        Ok(())
    }
}
