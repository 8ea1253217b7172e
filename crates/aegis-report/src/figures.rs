//! The figures of design §7, drawn with plotters from `summary.json`, each as
//! PNG and SVG. Text uses DejaVu Sans, embedded (no system fonts needed).

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use serde_json::Value;

use crate::{ReportError, Result};

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const SIZE: (u32, u32) = (900, 520);
const BLUE: RGBColor = RGBColor(49, 99, 166);
const GREEN: RGBColor = RGBColor(46, 139, 87);
const GREY: RGBColor = RGBColor(130, 130, 130);
const RED: RGBColor = RGBColor(190, 60, 50);
const ORANGE: RGBColor = RGBColor(220, 140, 40);

/// One rendered figure.
#[derive(Clone, Debug)]
pub struct Figure {
    /// File stem (`rtr-bars`, …).
    pub name: String,
    /// What was measured.
    pub caption: String,
    /// The SVG document.
    pub svg: String,
    /// The PNG bytes.
    pub png: Vec<u8>,
}

/// A figure that this input cannot support, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Skipped {
    /// The figure.
    pub name: String,
    /// Why it is not drawn.
    pub reason: String,
}

impl Skipped {
    fn new(name: &str, reason: &str) -> Skipped {
        Skipped {
            name: name.into(),
            reason: reason.into(),
        }
    }
}

/// A chart that can draw on any plotters backend.
trait Plot {
    fn name(&self) -> &'static str;
    fn caption(&self) -> String;
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String>;
}

fn e<E: std::fmt::Display>(err: E) -> String {
    err.to_string()
}

fn f(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn pair(v: &Value) -> Option<(f64, f64)> {
    Some((v.get(0)?.as_f64()?, v.get(1)?.as_f64()?))
}

fn arm_label(arm: &str) -> String {
    match arm {
        "A" => "A weak".into(),
        "B" => "B targeted".into(),
        "C" => "C blind".into(),
        "D" => "D random".into(),
        other => other.replace('_', " "),
    }
}

/// Title size and label areas of one chart.
struct Layout {
    font: u32,
    margin: u32,
    x_label: u32,
    y_label: u32,
}

/// The standard chart frame.
const STANDARD: Layout = Layout {
    font: 22,
    margin: 14,
    x_label: 50,
    y_label: 60,
};

type Cartesian =
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>;

/// A titled chart over `x × y`.
fn cartesian<'a, DB: DrawingBackend, T: AsRef<str>>(
    area: &'a DrawingArea<DB, Shift>,
    title: T,
    layout: Layout,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> std::result::Result<ChartContext<'a, DB, Cartesian>, String> {
    ChartBuilder::on(area)
        .caption(title.as_ref(), ("sans-serif", layout.font))
        .margin(layout.margin)
        .x_label_area_size(layout.x_label)
        .y_label_area_size(layout.y_label)
        .build_cartesian_2d(x, y)
        .map_err(e)
}

/// The legend box every chart with labelled series uses.
fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    position: SeriesLabelPosition,
) -> std::result::Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(e)
}

/// Draws a vertical error bar with caps.
fn error_bar<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    x: f64,
    lo: f64,
    hi: f64,
    cap: f64,
) -> std::result::Result<(), String> {
    let style = BLACK.stroke_width(2);
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(x, lo), (x, hi)],
            style,
        )))
        .map_err(e)?;
    for y in [lo, hi] {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x - cap, y), (x + cap, y)],
                style,
            )))
            .map_err(e)?;
    }
    Ok(())
}

struct RtrBars<'a>(&'a Value);

impl Plot for RtrBars<'_> {
    fn name(&self) -> &'static str {
        "rtr-bars"
    }
    fn caption(&self) -> String {
        format!(
            "Recovered-task rate per arm on the {} cells where weak-only A failed (bars), with Wilson 95% intervals.",
            self.0["n_a_fail"]
        )
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        // (arm, RTR, Wilson interval)
        type Bar = (String, f64, Option<(f64, f64)>);
        let arms: Vec<Bar> = self.0["arms"]
            .as_object()
            .into_iter()
            .flatten()
            .filter_map(|(k, a)| Some((k.clone(), f(&a["rtr"])?, pair(&a["rtr_wilson"]))))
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

struct RecoveryCompute<'a>(&'a Value);

impl Plot for RecoveryCompute<'_> {
    fn name(&self) -> &'static str {
        "recovery-compute"
    }
    fn caption(&self) -> String {
        "Recovery against compute: each arm's recovered-task rate (Wilson 95%) against its step-weighted strong duty cycle ρ."
            .into()
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let mut chart = cartesian(
            area,
            "Recovery vs strong-policy compute",
            STANDARD,
            -0.02..1.02,
            0.0..1.0,
        )?;
        chart
            .configure_mesh()
            .max_light_lines(0)
            .x_desc("duty cycle ρ (strong steps / executed steps)")
            .y_desc("RTR")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        let mut placed: Vec<(f64, f64)> = Vec::new();
        for (arm, a) in self.0["arms"].as_object().into_iter().flatten() {
            let (Some(rho), Some(rtr)) = (f(&a["duty_cycle"]), f(&a["rtr"])) else {
                continue;
            };
            // Stack labels of points that sit on top of each other; keep the
            // rightmost labels inside the plot.
            let crowd = placed
                .iter()
                .filter(|(x, y)| (x - rho).abs() < 0.05 && (y - rtr).abs() < 0.04)
                .count();
            placed.push((rho, rtr));
            let label_x = if rho > 0.8 { rho - 0.16 } else { rho + 0.015 };
            let label_y = rtr + 0.03 + 0.045 * crowd as f64;
            if let Some((lo, hi)) = pair(&a["rtr_wilson"]) {
                error_bar(&mut chart, rho, lo, hi, 0.008)?;
            }
            let colour = if arm == "B" { BLUE } else { GREY };
            chart
                .draw_series(std::iter::once(Circle::new((rho, rtr), 7, colour.filled())))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    arm_label(arm),
                    (label_x, label_y),
                    ("sans-serif", 15),
                )))
                .map_err(e)?;
        }
        Ok(())
    }
}

struct Forest<'a>(&'a Value);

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
        let tasks: Vec<&Value> = self.0["per_task"]
            .as_array()
            .into_iter()
            .flatten()
            .collect();
        let rows = tasks.len() as f64 + 1.0;
        let names: Vec<String> = tasks
            .iter()
            .map(|t| {
                format!(
                    "{} (n={})",
                    t["task"].as_str().unwrap_or("?"),
                    t["n_a_fail"]
                )
            })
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
            if let (Some(rtr), Some((lo, hi))) = (f(&t["rtr"]), pair(&t["wilson"])) {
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
        let b = &self.0["arms"]["B"];
        if let (Some(rtr), Some((lo, hi))) = (f(&b["rtr"]), pair(&b["rtr_wilson"])) {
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

struct StrataBars<'a>(&'a Value);

impl Plot for StrataBars<'_> {
    fn name(&self) -> &'static str {
        "strata"
    }
    fn caption(&self) -> String {
        "RTR difference of B over each control within each difficulty stratum, with paired-bootstrap 95% intervals; \
         hollow bars miss the discordant-pair floor (exact / mid-P only, not a confirmation)."
            .into()
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let strata = ["easy", "medium", "hard"];
        // The y range covers every drawn bar and interval, at least [−0.5, 1].
        let (mut y_lo, mut y_hi) = (-0.5f64, 1.0f64);
        for st in strata {
            for c in self.0["strata"][st]["primary"]
                .as_array()
                .into_iter()
                .flatten()
            {
                for v in [
                    f(&c["diff"]),
                    c["ci"].get(0).and_then(Value::as_f64),
                    c["ci"].get(1).and_then(Value::as_f64),
                ]
                .into_iter()
                .flatten()
                {
                    y_lo = y_lo.min(v - 0.05);
                    y_hi = y_hi.max(v + 0.05);
                }
            }
        }
        let mut chart = cartesian(
            area,
            "Within-stratum RTR differences",
            STANDARD,
            -0.5..2.5,
            y_lo..y_hi,
        )?;
        chart
            .configure_mesh()
            .max_light_lines(0)
            .disable_x_mesh()
            .x_labels(3)
            .x_label_formatter(&|x: &f64| {
                strata
                    .get(x.round() as usize)
                    .map(|s| s.to_string())
                    .unwrap_or_default()
            })
            .y_label_formatter(&|y: &f64| format!("{:.1}", if y.abs() < 1e-9 { 0.0 } else { *y }))
            .y_desc("RTR difference (B − other)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(-0.5, 0.0), (2.5, 0.0)],
                GREY,
            )))
            .map_err(e)?;
        let colours = [BLUE, GREEN, ORANGE];
        let slot = |name: &str| ["B>A", "B>C", "B>D"].iter().position(|n| *n == name);
        for (si, st) in strata.iter().enumerate() {
            for c in self.0["strata"][*st]["primary"]
                .as_array()
                .into_iter()
                .flatten()
            {
                let (Some(diff), Some(ci)) =
                    (f(&c["diff"]), slot(c["name"].as_str().unwrap_or("")))
                else {
                    continue;
                };
                let x = si as f64 - 0.25 + 0.25 * ci as f64;
                let colour = colours[ci];
                let style = if c["floor_met"] == true {
                    colour.filled()
                } else {
                    colour.stroke_width(2)
                };
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x - 0.1, 0.0), (x + 0.1, diff)],
                        style,
                    )))
                    .map_err(e)?;
                if let Some((lo, hi)) = pair(&c["ci"]) {
                    error_bar(&mut chart, x, lo, hi, 0.04)?;
                }
            }
        }
        for (ci, name) in ["B>A", "B>C", "B>D"].iter().enumerate() {
            let colour = colours[ci];
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [
                        (1.75 + 0.0, 0.95 - 0.08 * ci as f64),
                        (1.85, 0.91 - 0.08 * ci as f64),
                    ],
                    colour.filled(),
                )))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    name.to_string(),
                    (1.9, 0.96 - 0.08 * ci as f64),
                    ("sans-serif", 14),
                )))
                .map_err(e)?;
        }
        Ok(())
    }
}

struct Roc<'a>(&'a Value);

impl Plot for Roc<'_> {
    fn name(&self) -> &'static str {
        "roc"
    }
    fn caption(&self) -> String {
        let e = &self.0["auroc"]["early_window"];
        format!(
            "Early-window ROC of the {} signal (episode score = mean of its steps with t ≤ 0.3T), over {} episodes: \
             AUROC {:.3}, DeLong 95% CI {}.",
            self.0["auroc"]["signal"].as_str().unwrap_or("probe"),
            e["n_episodes"],
            e["auroc"].as_f64().unwrap_or(f64::NAN),
            pair(&e["delong_ci"]).map_or("—".into(), |(l, h)| format!("[{l:.3}, {h:.3}]"))
        )
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let mut chart = cartesian(area, "Early-window ROC", STANDARD, 0.0..1.0, 0.0..1.0)?;
        chart
            .configure_mesh()
            .max_light_lines(0)
            .x_desc("false-positive rate")
            .y_desc("true-positive rate (failures caught)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(LineSeries::new(vec![(0.0, 0.0), (1.0, 1.0)], GREY))
            .map_err(e)?;
        for (name, sig) in self.0["auroc"]["signals"].as_object().into_iter().flatten() {
            let points: Vec<(f64, f64)> = sig["early_window"]["roc"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(pair)
                .collect();
            let colour = if Some(name.as_str()) == self.0["auroc"]["signal"].as_str() {
                BLUE
            } else {
                ORANGE
            };
            let auc = sig["early_window"]["auroc"].as_f64().unwrap_or(f64::NAN);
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

struct AurocByFraction<'a>(&'a Value);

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
        chart
            .configure_mesh()
            .max_light_lines(0)
            .x_desc("read fraction f (steps with t ≤ fT)")
            .y_desc("AUROC")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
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
        let primary = self.0["auroc"]["signal"].as_str();
        let mut others = [ORANGE, GREEN, RED].into_iter().cycle();
        for (name, sig) in self.0["auroc"]["signals"].as_object().into_iter().flatten() {
            let colour = if Some(name.as_str()) == primary {
                BLUE
            } else {
                others.next().expect("cycle")
            };
            let rows: Vec<&Value> = sig["by_fraction"]
                .as_array()
                .into_iter()
                .flatten()
                .collect();
            let band: Vec<(f64, f64, f64)> = rows
                .iter()
                .filter_map(|r| {
                    Some((
                        f(&r["fraction"])?,
                        pair(&r["cluster_ci"])?.0,
                        pair(&r["cluster_ci"])?.1,
                    ))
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
                .filter_map(|r| Some((f(&r["fraction"])?, f(&r["auroc"])?)))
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

struct CostWedge<'a>(&'a Value);

impl Plot for CostWedge<'_> {
    fn name(&self) -> &'static str {
        "cost-wedge"
    }
    fn caption(&self) -> String {
        "Compute per step, in parameter-count units: always-strong pays C_s on every step; AEGIS pays C_w + C_probe on \
         every step plus C_s on the strong fraction ρ (a schematic from parameter counts, not wall-clock)."
            .into()
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        let costs = &self.0["settings"]["costs"];
        let (cw, cp, cs) = (
            f(&costs["weak"]).unwrap_or(0.45),
            f(&costs["probe"]).unwrap_or(0.0),
            f(&costs["strong"]).unwrap_or(4.14),
        );
        let rho = f(&self.0["arms"]["B"]["duty_cycle"]).ok_or("B's duty cycle is unknown")?;
        let top = cs.max(cw + cp + rho * cs) * 1.15;
        let mut chart = cartesian(
            area,
            format!("Cost per step (ρ = {rho:.3})"),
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
            .y_desc("compute units per step")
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
            (cw, BLUE, "weak C_w"),
            (cp, ORANGE, "probe C_probe"),
            (rho * cs, GREEN, "strong ρ·C_s"),
        ];
        let mut base = 0.0;
        for (height, colour, label) in segments {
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

struct Robustness<'a>(&'a Value);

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

struct AlphaSweep<'a>(&'a Value);

impl Plot for AlphaSweep<'_> {
    fn name(&self) -> &'static str {
        "alpha-sweep"
    }
    fn caption(&self) -> String {
        "Overhead against recovery over the calibration level α: B's recovered-task rate (Wilson 95%) on the headline \
         A-failing pool against its strong duty cycle, one point per α (descriptive; the headline α is filled)."
            .into()
    }
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
    ) -> std::result::Result<(), String> {
        // (α, duty cycle, RTR, Wilson interval, headline)
        type Point = (f64, f64, f64, Option<(f64, f64)>, bool);
        let points: Vec<Point> = self.0["alpha_sweep"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|p| {
                Some((
                    f(&p["alpha"])?,
                    f(&p["duty_cycle"])?,
                    f(&p["rtr"])?,
                    pair(&p["rtr_wilson"]),
                    p["headline"] == true,
                ))
            })
            .collect();
        let x_max = points.iter().map(|p| p.1).fold(0.05, f64::max) * 1.25;
        let mut chart = cartesian(
            area,
            "α sweep: overhead vs recovery",
            STANDARD,
            0.0..x_max,
            0.0..1.0,
        )?;
        chart
            .configure_mesh()
            .max_light_lines(0)
            .x_desc("duty cycle ρ of B (overhead)")
            .y_desc("RTR of B")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p.1, p.2)),
                BLUE.stroke_width(2),
            ))
            .map_err(e)?;
        for (alpha, rho, rtr, ci, headline) in &points {
            if let Some((lo, hi)) = ci {
                error_bar(&mut chart, *rho, *lo, *hi, x_max * 0.006)?;
            }
            let style = if *headline {
                BLUE.filled()
            } else {
                WHITE.filled()
            };
            chart
                .draw_series(std::iter::once(Circle::new((*rho, *rtr), 7, style)))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (*rho, *rtr),
                    7,
                    BLUE.stroke_width(2),
                )))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("α = {alpha}"),
                    (*rho + x_max * 0.02, *rtr - 0.07),
                    ("sans-serif", 14),
                )))
                .map_err(e)?;
        }
        Ok(())
    }
}

struct Strip<'a>(&'a Value);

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
        let episodes: Vec<&Value> = self.0["trajectory_strip"]["episodes"]
            .as_array()
            .into_iter()
            .flatten()
            .collect();
        let rows = episodes.len().max(1) as f64;
        let numbers = |ep: &Value, key: &str| -> Vec<f64> {
            ep[key]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_f64)
                .collect()
        };
        let max_step = episodes
            .iter()
            .flat_map(|ep| numbers(ep, "step"))
            .fold(1.0, f64::max)
            + 1.0;
        let scores: Vec<f64> = episodes
            .iter()
            .flat_map(|ep| numbers(ep, "score"))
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
                let outcome = match ep["success"].as_bool() {
                    Some(true) => "✓",
                    Some(false) => "✗",
                    None => "?",
                };
                format!(
                    "{}/{} {} {outcome}",
                    ep["task"].as_str().unwrap_or("?"),
                    ep["seed"],
                    ep["arm"].as_str().unwrap_or("?")
                )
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
            let steps = numbers(ep, "step");
            let score = ep["score"].as_array().cloned().unwrap_or_default();
            let strong = ep["strong"].as_array().cloned().unwrap_or_default();
            chart
                .draw_series(steps.iter().enumerate().map(|(i, x)| {
                    let colour = match score.get(i).and_then(Value::as_f64) {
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
                        .filter(|(i, _)| strong.get(*i).and_then(Value::as_u64) == Some(1))
                        .map(|(_, x)| {
                            Rectangle::new([(*x, y - 0.42), (*x + 1.0, y - 0.3)], GREEN.filled())
                        }),
                )
                .map_err(e)?;
            chart
                .draw_series(
                    numbers(ep, "fire")
                        .into_iter()
                        .map(|x| TriangleMarker::new((x + 0.5, y + 0.36), 7, BLACK.filled())),
                )
                .map_err(e)?;
        }
        Ok(())
    }
}

/// Draws `plot` as SVG and PNG into `dir`; `rgb` is the pixel buffer, reused
/// from figure to figure.
fn render(plot: &impl Plot, dir: &Path, rgb: &mut Vec<u8>) -> Result<Figure> {
    let name = plot.name();
    let fail = |reason: String| ReportError::Figure {
        name: name.to_string(),
        reason,
    };
    let mut svg = String::new();
    {
        let area = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        area.fill(&WHITE).map_err(|x| fail(x.to_string()))?;
        plot.draw(&area).map_err(fail)?;
        area.present().map_err(|x| fail(x.to_string()))?;
    }
    rgb.resize(SIZE.0 as usize * SIZE.1 as usize * 3, 0);
    {
        let area = BitMapBackend::with_buffer(rgb, SIZE).into_drawing_area();
        area.fill(&WHITE).map_err(|x| fail(x.to_string()))?;
        plot.draw(&area).map_err(fail)?;
        area.present().map_err(|x| fail(x.to_string()))?;
    }
    let png = encode_png(rgb).map_err(|e| fail(format!("PNG encoding: {e}")))?;
    for (path, bytes) in [
        (dir.join(format!("{name}.svg")), svg.as_bytes()),
        (dir.join(format!("{name}.png")), &png[..]),
    ] {
        std::fs::write(&path, bytes).map_err(|source| ReportError::Io { path, source })?;
    }
    Ok(Figure {
        name: name.to_string(),
        caption: plot.caption(),
        svg,
        png,
    })
}

/// The figure as PNG: the `Paeth` filter, then the png crate's `Fast`
/// compression (fdeflate, made for filtered image rows). Measured on the
/// paper-size report's nine figures: 5.3 ms and 392 KB in all, against
/// 13.1 ms and 365 KB for zlib's fastest level after `Sub`, and about 1 MB
/// for plotters' own PNG writer.
fn encode_png(rgb: &[u8]) -> std::result::Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, SIZE.0, SIZE.1);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Fast);
        encoder.set_filter(png::FilterType::Paeth);
        encoder.set_adaptive_filter(png::AdaptiveFilterType::NonAdaptive);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(rgb)?;
        writer.finish()?;
    }
    Ok(out)
}

/// Draws every figure the summary supports into `dir` (PNG and SVG) and returns them.
/// Figures whose data is absent (no scores, no replicate draws) are skipped and
/// listed in the second return value with the reason.
pub fn write_figures(s: &Value, dir: &Path) -> Result<(Vec<Figure>, Vec<Skipped>)> {
    // plotters keeps its fonts in a process-wide registry; registering the same
    // embedded bytes again is harmless.
    register_font("sans-serif", FontStyle::Normal, FONT).map_err(|_| ReportError::Figure {
        name: "font".into(),
        reason: "the embedded DejaVu Sans did not load".into(),
    })?;
    type Job<'a> = Box<dyn Fn(&mut Vec<u8>) -> Result<Figure> + Send + Sync + 'a>;
    let mut jobs: Vec<Job<'_>> = vec![
        Box::new(|rgb| render(&RtrBars(s), dir, rgb)),
        Box::new(|rgb| render(&RecoveryCompute(s), dir, rgb)),
        Box::new(|rgb| render(&Forest(s), dir, rgb)),
        Box::new(|rgb| render(&StrataBars(s), dir, rgb)),
    ];
    let mut skipped = Vec::new();
    if s["auroc"]["early_window"].is_object() {
        jobs.push(Box::new(|rgb| render(&Roc(s), dir, rgb)));
        jobs.push(Box::new(|rgb| render(&AurocByFraction(s), dir, rgb)));
    } else {
        for n in ["roc", "auroc-fraction"] {
            skipped.push(Skipped::new(n, "no step-score table (--scores) was given"));
        }
    }
    if s["arms"]["B"]["duty_cycle"].is_number() {
        jobs.push(Box::new(|rgb| render(&CostWedge(s), dir, rgb)));
    } else {
        skipped.push(Skipped::new(
            "cost-wedge",
            "needs B's steps and strong_steps in the cell table",
        ));
    }
    if s["robustness"]["contrasts"].is_object() {
        jobs.push(Box::new(|rgb| render(&Robustness(s), dir, rgb)));
    } else {
        skipped.push(Skipped::new(
            "robustness",
            "no cell carries more than one draw",
        ));
    }
    if s["trajectory_strip"]["episodes"]
        .as_array()
        .is_some_and(|e| !e.is_empty())
    {
        jobs.push(Box::new(|rgb| render(&Strip(s), dir, rgb)));
    } else {
        skipped.push(Skipped::new(
            "trajectory-strip",
            "needs per-step traces (--traces), which a cell table does not carry",
        ));
    }
    if s["alpha_sweep"].as_array().is_some_and(|p| p.len() >= 2) {
        jobs.push(Box::new(|rgb| render(&AlphaSweep(s), dir, rgb)));
    } else {
        skipped.push(Skipped::new(
            "alpha-sweep",
            "needs B runs at several α (an `alpha` column in the cell table)",
        ));
    }
    // Figures are independent: draw them on every core, keeping their order.
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(jobs.len())
        .max(1);
    let per_thread = jobs.len().div_ceil(threads);
    let figures: Vec<Result<Figure>> = std::thread::scope(|scope| {
        let handles: Vec<_> = jobs
            .chunks(per_thread)
            .map(|chunk| {
                scope.spawn(move || {
                    let mut rgb = Vec::new();
                    chunk.iter().map(|job| job(&mut rgb)).collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a figure thread panicked"))
            .collect()
    });
    Ok((figures.into_iter().collect::<Result<Vec<_>>>()?, skipped))
}
