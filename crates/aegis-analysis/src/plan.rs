//! The frozen pre-registration plan (`prereg.toml`) as `aegis analyze` reads
//! it: its `[analysis]` settings and its recorded `[[deviations]]`. The plan's
//! other tables belong to the runner and are not read here.

use serde::Deserialize;

/// The `[analysis]` table of a pre-registration plan and its recorded
/// `[[deviations]]`; other tables are the runner's and are ignored here.
#[derive(Clone, Debug, Default, Deserialize)]
pub struct Plan {
    /// The pre-registered analysis settings; an absent one takes the command line's value.
    #[serde(default)]
    pub analysis: PlanAnalysis,
    /// Deviations recorded when the plan was frozen (e.g. an accepted reuse
    /// of main seeds); each joins the summary's deviations.
    #[serde(default)]
    pub deviations: Vec<PlanDeviation>,
}

/// One `[[deviations]]` table of the plan: what, why, effect.
#[derive(Clone, Debug, Deserialize)]
pub struct PlanDeviation {
    /// What deviated.
    pub what: String,
    /// Why.
    pub why: String,
    /// What it changes.
    pub effect: String,
}

#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)] // each field is the `[analysis]` key of the same name
pub struct PlanAnalysis {
    pub boot: Option<usize>,
    pub seed: Option<u64>,
    pub fwer: Option<f64>,
    pub fdr: Option<f64>,
    pub floor_discordant: Option<u64>,
    pub floor_a_fail: Option<usize>,
    pub floor_episodes: Option<usize>,
    pub redraws: Option<usize>,
    pub power_effect: Option<f64>,
    pub cluster_boot: Option<usize>,
    pub early_window: Option<f64>,
    pub alpha: Option<f64>,
    pub cost_weak: Option<f64>,
    pub cost_probe: Option<f64>,
    pub cost_strong: Option<f64>,
    pub parity_tolerance: Option<Vec<f64>>,
}

impl Plan {
    /// Parses a plan's TOML text; the error says which key or value is bad
    /// (the caller adds the file name).
    pub fn from_toml_str(text: &str) -> Result<Plan, String> {
        let plan: Plan = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
        if let Some(t) = &plan.analysis.parity_tolerance {
            if t.len() != 2 {
                return Err(format!(
                    "[analysis] parity_tolerance = {t:?}: expected two numbers [lo, hi]"
                ));
            }
        }
        Ok(plan)
    }
}

/// A TOML error on one line: where (line and column, from its span) and what,
/// without the multi-line snippet whose caret would point at nothing once joined.
pub(crate) fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let what = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            let found = text
                .get(span.clone())
                .map(|s| s.lines().next().unwrap_or("").trim())
                .filter(|s| !s.is_empty())
                .map(|s| format!(" (at `{s}`)"))
                .unwrap_or_default();
            format!("line {line}, column {column}: {what}{found}")
        }
        None => what,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_reads_its_settings_and_deviations_and_names_a_bad_key() {
        let p = Plan::from_toml_str(
            "[grid]\nseeds = 3\n[analysis]\nboot = 50\nparity_tolerance = [0.9, 1.1]\n\
             [[deviations]]\nwhat = \"w\"\nwhy = \"y\"\neffect = \"e\"\n",
        )
        .unwrap();
        assert_eq!(p.analysis.boot, Some(50));
        assert_eq!(p.analysis.parity_tolerance, Some(vec![0.9, 1.1]));
        assert_eq!(p.deviations.len(), 1);
        assert_eq!(p.deviations[0].why, "y");
        let e = Plan::from_toml_str("[analysis]\nbooot = 5\n").unwrap_err();
        assert!(
            e.contains("booot") && e.starts_with("line 2, column 1:"),
            "{e}"
        );
        let e = Plan::from_toml_str("[analysis]\nparity_tolerance = [0.9]\n").unwrap_err();
        assert!(e.contains("two numbers"), "{e}");
    }
}
