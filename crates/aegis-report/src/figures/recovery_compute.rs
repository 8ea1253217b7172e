//! Recovery against compute: each arm's recovered-task rate against its strong duty cycle.

use super::*;

pub(super) struct RecoveryCompute<'a>(pub(super) &'a Summary);

/// One arm's point: duty cycle and RTR, with the RTR's Wilson interval.
struct Point<'a> {
    arm: &'a str,
    at: (f64, f64),
    ci: Option<(f64, f64)>,
}

/// The radius of a lone marker, and how much wider each ring around it is.
const R: i32 = 7;
const RING: i32 = 5;

impl Plot for RecoveryCompute<'_> {
    fn name(&self) -> &'static str {
        "recovery-compute"
    }
    fn caption(&self) -> String {
        "Recovery against compute: each arm's recovered-task rate (Wilson 95%) against its step-weighted strong duty cycle ρ; \
         arms at the same point share one label and nest their markers (a ring around a dot)."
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
            // A little beyond [0, 1], so markers (and rings) at the ends show whole.
            -0.03..1.03,
            -0.04..1.02,
        )?;
        plain_axes(
            &mut chart,
            "duty cycle ρ (strong steps / executed steps)",
            "RTR",
        )?;
        // Arms at (nearly) the same pixel form one group: one label naming them
        // all, markers nested from a wide ring (the first) to a dot (the last).
        let mut groups: Vec<Vec<Point>> = Vec::new();
        for (arm, a) in &self.0.arms {
            let (Some(rho), Some(rtr)) = (a.duty_cycle, a.rtr) else {
                continue;
            };
            let point = Point {
                arm,
                at: (rho, rtr),
                ci: pair(a.rtr_wilson),
            };
            let near = |q: &Point| {
                let (a, b) = (chart.backend_coord(&q.at), chart.backend_coord(&point.at));
                (a.0 - b.0).abs() <= 3 && (a.1 - b.1).abs() <= 3
            };
            match groups.iter_mut().find(|g| near(&g[0])) {
                Some(group) => group.push(point),
                None => groups.push(vec![point]),
            }
        }
        const CAP: f64 = 0.008;
        let radius = |group: &[Point]| R + RING * (group.len() as i32 - 1);
        let mut labels = Labeller::new(&chart, 15);
        for group in &groups {
            labels.marker(&chart, group[0].at, radius(group));
            for p in group {
                if let Some(ci) = p.ci {
                    labels.bar(&chart, p.at.0, ci, CAP);
                }
            }
        }
        for group in &groups {
            for p in group {
                if let Some((lo, hi)) = p.ci {
                    error_bar(&mut chart, p.at.0, lo, hi, CAP)?;
                }
            }
        }
        for group in &groups {
            for (k, p) in group.iter().enumerate() {
                let colour = if p.arm == "B" { BLUE } else { GREY };
                let r = radius(&group[k..]);
                let style = if k + 1 == group.len() {
                    colour.filled()
                } else {
                    colour.stroke_width(3)
                };
                chart
                    .draw_series(std::iter::once(Circle::new(p.at, r, style)))
                    .map_err(e)?;
            }
        }
        for group in &groups {
            let names: Vec<String> = group.iter().map(|p| arm_label(p.arm)).collect();
            labels.place(
                &mut chart,
                group[0].at,
                radius(group),
                None,
                &names.join(", "),
                &BESIDE,
            )?;
        }
        Ok(())
    }
}
