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
    /// What the runner froze beside the analysis: the world, the policies,
    /// the grid and the hashes of its inputs (absent from hand-written plans).
    #[serde(default)]
    pub runner: Option<PlanRunner>,
}

/// The plan's `[runner]` table, as far as the report shows it; other keys are ignored.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(default)]
#[allow(missing_docs)] // each field is the `[runner]` key of the same name
pub struct PlanRunner {
    pub world: Option<String>,
    pub config_sha256: Option<String>,
    pub probe_sha256: Option<String>,
    pub thresholds_sha256: Option<String>,
    pub tasks: Vec<u64>,
    pub main_seeds: Option<[u64; 2]>,
    pub arms: Vec<String>,
    pub policies: std::collections::BTreeMap<String, PlanPolicy>,
}

/// One `[runner.policies.ROLE]` table.
#[derive(Clone, Debug, Deserialize)]
#[allow(missing_docs)]
pub struct PlanPolicy {
    pub source: String,
    pub weights_sha256: String,
}

impl Plan {
    /// The summary's record of what was run, from `[runner]` (and the headline α).
    pub fn setup(&self) -> Option<crate::summary::Setup> {
        let r = self.runner.as_ref()?;
        Some(crate::summary::Setup {
            world: r.world.clone(),
            policies: r
                .policies
                .iter()
                .map(|(role, p)| {
                    (
                        role.clone(),
                        crate::summary::PolicyRecord {
                            source: p.source.clone(),
                            weights_sha256: p.weights_sha256.clone(),
                        },
                    )
                })
                .collect(),
            tasks: r.tasks.clone(),
            main_seeds: r.main_seeds,
            arms: r.arms.clone(),
            alpha: self.analysis.alpha,
            config_sha256: r.config_sha256.clone(),
            probe_sha256: r.probe_sha256.clone(),
            thresholds_sha256: r.thresholds_sha256.clone(),
        })
    }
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

    #[test]
    fn the_runner_table_becomes_the_summary_setup() {
        let p = Plan::from_toml_str(
            "[analysis]\nalpha = 0.1\n[runner]\nworld = \"embedded\"\nconfig_sha256 = \"abc\"\n\
             tasks = [0, 1, 2]\nmain_seeds = [1000, 1070]\narms = [\"A\", \"B\"]\nalpha_sweep = []\n\
             [runner.policies.weak]\nsource = \"shipped\"\nweights_sha256 = \"ff00\"\n",
        )
        .unwrap();
        let s = p.setup().unwrap();
        assert_eq!(s.world.as_deref(), Some("embedded"));
        assert_eq!(s.tasks, [0, 1, 2]);
        assert_eq!(s.main_seeds, Some([1000, 1070]));
        assert_eq!(s.alpha, Some(0.1));
        assert_eq!(s.policies["weak"].weights_sha256, "ff00");
        assert!(Plan::from_toml_str("[analysis]\n")
            .unwrap()
            .setup()
            .is_none());
    }
}
