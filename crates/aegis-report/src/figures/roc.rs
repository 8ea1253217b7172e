//! ROC curves of the probe and the complementary signals.

use super::*;

pub(super) struct Roc<'a>(pub(super) &'a Summary);

impl Plot for Roc<'_> {
    fn name(&self) -> &'static str {
        "roc"
    }
    fn caption(&self) -> String {
        // Drawn only when the early window is defined (`write_figures`).
        let auroc = self.0.auroc.as_ref();
        let e = auroc.and_then(|a| a.early_window.as_ref());
        format!(
            "Early-window ROC of the {} signal (episode score = mean of its steps with t ≤ 0.3T), over {} episodes: \
             AUROC {:.3}, DeLong 95% CI {}.",
            auroc.map_or("probe", |a| a.signal.as_str()),
            e.map_or("no".into(), |e| e.n_episodes.to_string()),
            e.and_then(|e| e.auroc).unwrap_or(f64::NAN),
            pair(e.and_then(|e| e.delong_ci)).map_or("—".into(), |(l, h)| format!("[{l:.3}, {h:.3}]"))
        )
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let mut chart = cartesian(area, "Early-window ROC", STANDARD, 0.0..1.0, 0.0..1.0)?;
        plain_axes(
            &mut chart,
            "false-positive rate",
            "true-positive rate (failures caught)",
        )?;
        chart
            .draw_series(LineSeries::new(vec![(0.0, 0.0), (1.0, 1.0)], GREY))
            .map_err(e)?;
        let auroc = self.0.auroc.as_ref();
        for (name, sig) in auroc.into_iter().flat_map(|a| &a.signals) {
            let points: Vec<(f64, f64)> = sig
                .early_window
                .roc
                .iter()
                .flatten()
                .map(|&[fpr, tpr]| (fpr, tpr))
                .collect();
            let colour = auroc.map_or(BLUE, |a| signal_colour(a, name));
            let auc = sig.early_window.auroc.unwrap_or(f64::NAN);
            chart
                .draw_series(LineSeries::new(points, colour.stroke_width(3)))
                .map_err(e)?
                .label(format!("{name} (AUROC {auc:.3})"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                });
        }
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        Ok(())
    }
}
