//! The per-step trajectory strip of selected episodes.

use aegis_analysis::summary::StripEpisode;

use super::*;

pub(super) struct Strip<'a>(pub(super) &'a Summary);

impl Plot for Strip<'_> {
    fn name(&self) -> &'static str {
        "trajectory-strip"
    }
    fn caption(&self) -> String {
        "Per-step view of selected episodes: colour is the logged risk score (grey low, red high; black a fault), the \
         green band marks steps driven by the strong policy, triangles mark gate fires; ✓/✗ is the episode outcome."
            .into()
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let episodes: &[StripEpisode] = self
            .0
            .trajectory_strip
            .as_ref()
            .map_or(&[], |t| &t.episodes);
        let rows = episodes.len().max(1) as f64;
        let steps_of = |v: &[u64]| -> Vec<f64> { v.iter().map(|&t| t as f64).collect() };
        let max_step = episodes
            .iter()
            .flat_map(|ep| steps_of(&ep.step))
            .fold(1.0, f64::max)
            + 1.0;
        // Faults (null scores) are drawn black and stay out of the colour scale.
        let scores: Vec<f64> = episodes
            .iter()
            .flat_map(|ep| ep.score.iter().flatten().copied())
            .collect();
        let (lo, hi) = scores
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(*x), b.max(*x))
            });
        let span = if hi > lo { hi - lo } else { 1.0 };
        let labels: Vec<String> = episodes
            .iter()
            .map(|ep| {
                let outcome = match ep.success {
                    Some(true) => "✓",
                    Some(false) => "✗",
                    None => "?",
                };
                format!("{}/{} {} {outcome}", ep.task, ep.seed, ep.arm)
            })
            .collect();
        // Room for the longest label (about 7 px per character at the tick font).
        let widest = labels.iter().map(|l| l.chars().count()).max().unwrap_or(0) as u32;
        let mut chart = cartesian(
            area,
            "Trajectory strip",
            Layout {
                font: 22,
                margin: 14,
                x_label: 45,
                y_label: (widest * 7 + 16).clamp(150, 420),
            },
            0.0..max_step,
            -0.5..rows - 0.5,
        )?;
        chart
            .configure_mesh()
            .max_light_lines(0)
            .disable_mesh()
            .y_labels(episodes.len().max(1))
            .y_label_formatter(&|y: &f64| {
                let i = y.round();
                if (y - i).abs() > 1e-6 || i < 0.0 {
                    return String::new();
                }
                labels
                    .get(labels.len().saturating_sub(1 + i as usize))
                    .cloned()
                    .unwrap_or_default()
            })
            .x_desc("step")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(e)?;
        for (k, ep) in episodes.iter().enumerate() {
            let y = (episodes.len() - 1 - k) as f64;
            let steps = steps_of(&ep.step);
            let (score, strong) = (&ep.score, &ep.strong);
            chart
                .draw_series(steps.iter().enumerate().map(|(i, x)| {
                    let colour = match score.get(i).copied().flatten() {
                        Some(v) => {
                            let r = ((v - lo) / span).clamp(0.0, 1.0);
                            RGBColor(
                                (170.0 + 40.0 * r) as u8,
                                (170.0 - 120.0 * r) as u8,
                                (170.0 - 120.0 * r) as u8,
                            )
                        }
                        None => BLACK,
                    };
                    Rectangle::new([(*x, y - 0.28), (*x + 1.0, y + 0.28)], colour.filled())
                }))
                .map_err(e)?;
            chart
                .draw_series(
                    steps
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| strong.get(*i) == Some(&1))
                        .map(|(_, x)| {
                            Rectangle::new([(*x, y - 0.42), (*x + 1.0, y - 0.3)], GREEN.filled())
                        }),
                )
                .map_err(e)?;
            chart
                .draw_series(
                    steps_of(&ep.fire)
                        .into_iter()
                        .map(|x| TriangleMarker::new((x + 0.5, y + 0.36), 7, BLACK.filled())),
                )
                .map_err(e)?;
        }
        Ok(())
    }
}
