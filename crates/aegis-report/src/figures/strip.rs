//! The per-step trajectory strip of selected episodes.

use aegis_analysis::summary::StripEpisode;

use super::*;

pub(super) struct Strip<'a>(pub(super) &'a Summary);

impl Plot for Strip<'_> {
    fn name(&self) -> &'static str {
        "trajectory-strip"
    }
    fn caption(&self) -> String {
        let strip = self.0.trajectory_strip.as_ref();
        let shown = strip.map_or(0, |t| t.episodes.len());
        let traced = strip.map_or(0, |t| t.episodes_with_traces);
        format!(
            "Per-step view of {shown} of the {traced} traced episodes, chosen in (task, seed) order: first A/B pairs on \
             cells where A failed and B recovered (at most a quarter of the rows), then B episodes where the gate \
             fired and the episode still failed (at most a quarter), then B successes where it never fired. Colour \
             is the logged risk score, scaled from the lowest to the highest shown (grey low, red high; black a \
             fault), the green band marks steps driven by the strong policy, triangles mark gate fires; ✓/✗ is the \
             episode outcome."
        )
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
        let width = area.dim_in_pixel().0;
        let (area, key) = area.split_horizontally(width.saturating_sub(KEY_WIDTH));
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
            &area,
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
            .x_label_formatter(&tick)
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
                        Some(v) => ramp((v - lo) / span),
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
        draw_key(&key, lo, hi)
    }
}

/// The width of the key beside the strip, in pixels.
const KEY_WIDTH: u32 = 150;

/// The score colour at `r` in [0, 1]: grey at the lowest shown score, red at the highest.
fn ramp(r: f64) -> RGBColor {
    let r = r.clamp(0.0, 1.0);
    RGBColor(
        (170.0 + 40.0 * r) as u8,
        (170.0 - 120.0 * r) as u8,
        (170.0 - 120.0 * r) as u8,
    )
}

/// The key: the score ramp from `lo` to `hi`, the fault colour, the strong
/// band, the fire marker and the outcome marks, in pixels of `key`.
fn draw_key<DB: DrawingBackend>(
    key: &DrawingArea<DB, Shift>,
    lo: f64,
    hi: f64,
) -> std::result::Result<(), String> {
    let text = |s: &str, at: (i32, i32)| Text::new(s.to_string(), at, ("sans-serif", 13));
    let (x, w) = (8, 18);
    let mut y = 60;
    key.draw(&text("risk score", (x, y))).map_err(e)?;
    y += 22;
    // The ramp, high at the top.
    const STEPS: i32 = 40;
    const HEIGHT: i32 = 120;
    for i in 0..STEPS {
        let r = 1.0 - f64::from(i) / f64::from(STEPS - 1);
        let top = y + HEIGHT * i / STEPS;
        let bottom = y + HEIGHT * (i + 1) / STEPS;
        key.draw(&Rectangle::new(
            [(x, top), (x + w, bottom)],
            ramp(r).filled(),
        ))
        .map_err(e)?;
    }
    let value = |v: f64| {
        if v.is_finite() {
            format!("{v:.2}")
        } else {
            "—".into()
        }
    };
    key.draw(&text(&format!("{} high", value(hi)), (x + w + 6, y - 2)))
        .map_err(e)?;
    key.draw(&text(
        &format!("{} low", value(lo)),
        (x + w + 6, y + HEIGHT - 12),
    ))
    .map_err(e)?;
    y += HEIGHT + 16;
    key.draw(&Rectangle::new([(x, y), (x + w, y + 14)], BLACK.filled()))
        .map_err(e)?;
    key.draw(&text("fault (no score)", (x + w + 6, y)))
        .map_err(e)?;
    y += 26;
    key.draw(&Rectangle::new(
        [(x, y + 4), (x + w, y + 9)],
        GREEN.filled(),
    ))
    .map_err(e)?;
    key.draw(&text("strong policy", (x + w + 6, y)))
        .map_err(e)?;
    y += 26;
    key.draw(&TriangleMarker::new((x + w / 2, y + 7), 7, BLACK.filled()))
        .map_err(e)?;
    key.draw(&text("gate fires", (x + w + 6, y))).map_err(e)?;
    y += 26;
    key.draw(&text("✓ / ✗  success / failure", (x, y)))
        .map_err(e)?;
    Ok(())
}
