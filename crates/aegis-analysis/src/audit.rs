//! Auditing someone else's published table: its numbers against each other,
//! and every p-value and adjustment recomputed from its counts.
//!
//! The input is [`PublishedTable`] (read from TOML by `aegis audit`; the
//! format is documented in `docs/audit.md` with a worked example).

use std::collections::BTreeMap;

use serde::Deserialize;
use serde_json::{json, Value};

use crate::stats::{benjamini_hochberg, holm, mcnemar_greater};

/// A published table, as printed.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PublishedTable {
    /// Pool sizes and tolerances.
    pub table: TableMeta,
    /// Per-arm rows, by arm name (`A`, `B`, …).
    #[serde(default)]
    pub arms: BTreeMap<String, PublishedArm>,
    /// Paired contrasts of B against another arm.
    #[serde(default)]
    pub contrasts: Vec<PublishedContrast>,
}

impl PublishedTable {
    /// Parses the TOML of `docs/audit.md`; the error says which key or value
    /// is bad (the caller adds the file name).
    pub fn from_toml_str(text: &str) -> Result<PublishedTable, String> {
        let t: PublishedTable =
            toml::from_str(text).map_err(|e| crate::plan::toml_error(text, &e))?;
        t.check_names()?;
        Ok(t)
    }

    /// As [`PublishedTable::from_toml_str`], from the same document as JSON
    /// (the Python package's `audit(dict)`).
    pub fn from_json_str(text: &str) -> Result<PublishedTable, String> {
        let t: PublishedTable = serde_json::from_str(text).map_err(|e| e.to_string())?;
        t.check_names()?;
        Ok(t)
    }

    /// Every arm key and every contrast's `other` is an arm of the protocol,
    /// and there is at least one arm: a misspelt arm would otherwise drop the
    /// checks that read it without a word.
    fn check_names(&self) -> Result<(), String> {
        let valid = || {
            crate::Arm::ALL
                .iter()
                .map(|a| a.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        if self.arms.is_empty() {
            return Err(format!(
                "the table lists no arms ([arms.A], [arms.B], ...), so there is nothing to check; arms: {}",
                valid()
            ));
        }
        for name in self.arms.keys() {
            if crate::Arm::parse(name).is_err() {
                return Err(format!(
                    "[arms.{name}]: unknown arm {name:?} (valid: {})",
                    valid()
                ));
            }
        }
        for c in &self.contrasts {
            if crate::Arm::parse(&c.other).is_err() {
                return Err(format!(
                    "contrast {}: other = {:?} is not an arm (valid: {})",
                    c.name,
                    c.other,
                    valid()
                ));
            }
        }
        Ok(())
    }
}

/// The table's header facts.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableMeta {
    /// A title for the output.
    #[serde(default)]
    pub title: String,
    /// Where the table is printed (paper, section).
    #[serde(default)]
    pub source: String,
    /// Paired cells (task × seed) per arm.
    pub n_cells: u64,
    /// Cells where weak-only A failed (the RTR pool).
    pub n_a_fail: u64,
    /// Absolute tolerance for printed rates (0.0015 suits three decimals).
    #[serde(default = "default_rate_tolerance")]
    pub rate_tolerance: f64,
    /// Relative tolerance for printed p-values (0.05 suits two significant digits).
    #[serde(default = "default_p_tolerance")]
    pub p_tolerance: f64,
}

fn default_rate_tolerance() -> f64 {
    0.0015
}
fn default_p_tolerance() -> f64 {
    0.05
}

/// One arm's printed numbers (any may be absent).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PublishedArm {
    /// Marginal success rate.
    pub marginal: Option<f64>,
    /// Recovered-task rate on the A-failing pool.
    pub rtr: Option<f64>,
    /// Successes over all cells.
    pub success: Option<u64>,
    /// A-failures this arm recovered.
    pub recovered: Option<u64>,
    /// A-successes this arm kept.
    pub preserved: Option<u64>,
    /// A-successes this arm lost.
    pub disrupted: Option<u64>,
    /// recovered / disrupted as printed.
    pub recover_disrupt: Option<f64>,
}

/// One printed contrast `B > other`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PublishedContrast {
    /// Label, e.g. `B>C`.
    pub name: String,
    /// The other arm (a key of `arms`).
    pub other: String,
    /// `primary` (Holm) or `secondary` (BH).
    #[serde(default = "primary")]
    pub family: String,
    /// Discordant pairs B won.
    pub b_wins: Option<u64>,
    /// Discordant pairs the other arm won.
    pub other_wins: Option<u64>,
    /// Printed one-sided exact p (unadjusted).
    pub p: Option<f64>,
    /// Printed Holm-adjusted p.
    pub p_holm: Option<f64>,
    /// Printed BH-adjusted p.
    pub p_bh: Option<f64>,
    /// Printed RTR difference B − other.
    pub diff: Option<f64>,
    /// Printed claim that the contrast was won.
    pub won: Option<bool>,
}

fn primary() -> String {
    "primary".into()
}

struct Findings {
    checks: usize,
    contradictions: Vec<String>,
    notes: Vec<String>,
}

impl Findings {
    fn check(&mut self, ok: bool, what: impl FnOnce() -> String) {
        self.checks += 1;
        if !ok {
            self.contradictions.push(what());
        }
    }
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs())
}

/// Audits the table; returns the JSON report (`checks`, `contradictions`,
/// `notes`, `recomputed`).
pub fn audit(t: &PublishedTable) -> Value {
    let mut f = Findings {
        checks: 0,
        contradictions: Vec::new(),
        notes: Vec::new(),
    };
    let (n, pool) = (t.table.n_cells, t.table.n_a_fail);
    if n == 0 || pool == 0 {
        f.notes.push(format!(
            "n_cells = {n}, n_a_fail = {pool}: rates over an empty pool are undefined, so rate checks are skipped"
        ));
    }
    let a_succ = n.saturating_sub(pool);
    let rt = t.table.rate_tolerance;
    f.check(pool <= n, || {
        format!("n_a_fail = {pool} exceeds n_cells = {n}")
    });
    for (name, a) in &t.arms {
        if let (Some(s), Some(m)) = (a.success, a.marginal) {
            f.check(n == 0 || (s as f64 / n as f64 - m).abs() <= rt, || {
                format!(
                    "arm {name}: marginal {m} but success {s}/{n} = {:.4}",
                    s as f64 / n as f64
                )
            });
        }
        if let (Some(r), Some(rtr)) = (a.recovered, a.rtr) {
            f.check(
                pool == 0 || (r as f64 / pool as f64 - rtr).abs() <= rt,
                || {
                    format!(
                        "arm {name}: RTR {rtr} but recovered {r}/{pool} = {:.4}",
                        r as f64 / pool as f64
                    )
                },
            );
        }
        if let Some(r) = a.recovered {
            f.check(r <= pool, || {
                format!("arm {name}: recovered {r} exceeds the A-failing pool {pool}")
            });
        }
        if let (Some(p), Some(d)) = (a.preserved, a.disrupted) {
            f.check(p + d == a_succ, || {
                format!("arm {name}: preserved {p} + disrupted {d} = {} but A succeeded on {a_succ} cells", p + d)
            });
        }
        if let (Some(s), Some(r), Some(p)) = (a.success, a.recovered, a.preserved) {
            f.check(s == r + p, || {
                format!(
                    "arm {name}: success {s} but recovered {r} + preserved {p} = {}",
                    r + p
                )
            });
        }
        if let (Some(ratio), Some(r), Some(d)) = (a.recover_disrupt, a.recovered, a.disrupted) {
            if d > 0 {
                f.check((r as f64 / d as f64 - ratio).abs() <= 0.05 + 1e-9, || {
                    format!(
                        "arm {name}: recover:disrupt {ratio} but {r}/{d} = {:.2}",
                        r as f64 / d as f64
                    )
                });
            }
        }
        if name == "A" {
            if let Some(s) = a.success {
                f.check(s == a_succ, || {
                    format!("arm A: success {s} but n_cells − n_a_fail = {a_succ}")
                });
            }
            if let Some(r) = a.recovered {
                f.check(r == 0, || {
                    format!("arm A recovers {r} of its own failures (must be 0)")
                });
            }
        }
    }

    // Contrasts: counts against the arm rows, then p-values from the counts.
    let b = t.arms.get("B");
    let mut recomputed = Vec::new();
    for c in &t.contrasts {
        f.check(c.family == "primary" || c.family == "secondary", || {
            format!(
                "{}: family {:?} is neither \"primary\" nor \"secondary\"",
                c.name, c.family
            )
        });
        f.check(t.arms.contains_key(&c.other) || c.b_wins.is_some(), || {
            format!(
                "{}: other arm {:?} has no [arms] entry and the contrast prints no counts",
                c.name, c.other
            )
        });
        let other = t.arms.get(&c.other);
        let (rb, ro) = (b.and_then(|a| a.recovered), other.and_then(|a| a.recovered));
        if let (Some(bw), Some(ow)) = (c.b_wins, c.other_wins) {
            if c.other == "A" {
                f.check(ow == 0, || {
                    format!(
                        "{}: A cannot win on its own failing pool, but other_wins = {ow}",
                        c.name
                    )
                });
                if let Some(rb) = rb {
                    f.check(bw == rb, || {
                        format!(
                            "{}: B wins {bw} but B recovered {rb} (they are the same cells)",
                            c.name
                        )
                    });
                }
            }
            if let (Some(rb), Some(ro)) = (rb, ro) {
                f.check(bw as i64 - ow as i64 == rb as i64 - ro as i64, || {
                    format!(
                        "{}: discordant {bw}:{ow} gives a net {} but recoveries {rb} − {ro} = {}",
                        c.name,
                        bw as i64 - ow as i64,
                        rb as i64 - ro as i64
                    )
                });
                f.check(bw <= rb && ow <= ro, || {
                    format!(
                        "{}: impossible counts: B wins {bw} of B's {rb} recoveries and {} wins {ow} of its {ro}; \
                         a side cannot win more cells than it recovered",
                        c.name, c.other
                    )
                });
            }
        }
        if let (Some(d), Some(rb), Some(ro), true) = (c.diff, rb, ro, pool > 0) {
            let want = (rb as f64 - ro as f64) / pool as f64;
            f.check((d - want).abs() <= 2.0 * rt, || {
                format!(
                    "{}: RTR difference {d} but ({rb} − {ro})/{pool} = {want:.4}",
                    c.name
                )
            });
        }
        let tail = match (c.b_wins, c.other_wins) {
            (Some(bw), Some(ow)) => Some(mcnemar_greater(bw, ow)),
            _ => None,
        };
        if let (Some(tail), Some(p)) = (tail, c.p) {
            f.check(close(tail.p, p, t.table.p_tolerance), || {
                format!(
                    "{}: printed p {p:.3e} but the exact one-sided p from {}:{} is {:.3e}",
                    c.name,
                    c.b_wins.unwrap_or(0),
                    c.other_wins.unwrap_or(0),
                    tail.p
                )
            });
        }
        recomputed.push((c, tail));
    }
    // Adjustments over each family, from the recomputed p-values.
    let mut recomputed_json = Vec::new();
    for family in ["primary", "secondary"] {
        let members: Vec<&(&PublishedContrast, Option<crate::stats::TailP>)> = recomputed
            .iter()
            .filter(|(c, _)| c.family == family)
            .collect();
        let complete = members.iter().all(|(_, t)| t.is_some());
        if family == "primary" && !members.is_empty() && members.len() != 3 {
            f.notes.push(format!(
                "the primary family lists {} contrasts; the pre-registered family is B>A, B>C, B>D (Holm over 3)",
                members.len()
            ));
        }
        let ps: Vec<f64> = members.iter().filter_map(|(_, t)| t.map(|t| t.p)).collect();
        let adjusted = if !complete {
            if !members.is_empty() {
                f.notes.push(format!("{family} family: some contrasts lack discordant counts, so adjustments are not recomputed"));
            }
            vec![f64::NAN; members.len()]
        } else if family == "primary" {
            holm(&ps)
        } else {
            benjamini_hochberg(&ps)
        };
        for ((c, tail), adj) in members.iter().zip(adjusted) {
            let printed_adj = if family == "primary" {
                c.p_holm
            } else {
                c.p_bh
            };
            if let (Some(printed), true) = (printed_adj, adj.is_finite()) {
                f.check(close(adj, printed, t.table.p_tolerance), || {
                    format!(
                        "{}: printed {} p {printed:.3e} but recomputing from the counts gives {adj:.3e}",
                        c.name,
                        if family == "primary" { "Holm-adjusted" } else { "BH-adjusted" }
                    )
                });
            }
            let level = if family == "primary" { 0.05 } else { 0.10 };
            if let (Some(true), true) = (c.won, adj.is_finite()) {
                f.check(adj < level, || {
                    format!(
                        "{}: claimed won, but the adjusted p {adj:.3e} ≥ {level}",
                        c.name
                    )
                });
            }
            recomputed_json.push(json!({
                "name": c.name,
                "family": family,
                "p": tail.map(|t| t.p),
                "mid_p": tail.map(|t| t.mid_p),
                "adjusted": if adj.is_finite() { json!(adj) } else { Value::Null },
            }));
        }
    }
    json!({
        "title": t.table.title,
        "source": t.table.source,
        "checks": f.checks,
        "contradictions": f.contradictions,
        "notes": f.notes,
        "recomputed": recomputed_json,
    })
}
