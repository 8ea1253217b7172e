//! `aegis audit`: check a published table against itself.

use std::path::PathBuf;

use aegis_analysis::audit::{audit, PublishedTable};
use anyhow::{Context, Result};

use crate::output::write_json;

/// Check a published RTR table for internal consistency.
///
/// Checks marginals against counts, recoveries + preserved = successes,
/// preserved + disrupted = A's successes, discordant pairs against recovery
/// counts (B wins − other wins = B recovered − other recovered; both-recover ≥ 0),
/// RTR differences, and recomputes every one-sided exact p-value and its Holm
/// (primary) or BH (secondary) adjustment from the printed counts. The TOML
/// format is in docs/audit.md; a worked example (the paper's own tables) is
/// examples/audit/paper_table.toml. Exits 0 when consistent, 3 when it finds a
/// contradiction, 1 on unreadable input.
#[derive(clap::Args, Debug)]
pub struct AuditArgs {
    /// The published table as TOML.
    #[arg(long, value_name = "PUBLISHED.toml")]
    table: PathBuf,
    /// Also write the findings as JSON (`-` for standard output).
    #[arg(long, value_name = "F.json")]
    out: Option<PathBuf>,
}

/// Exit status when the audit finds contradictions.
pub const CONTRADICTIONS_FOUND: i32 = 3;

/// Runs the audit; returns whether the table is consistent.
pub fn run(args: AuditArgs) -> Result<bool> {
    if let Some(out) = &args.out {
        crate::output::check_output_path(out)?;
    }
    let text = std::fs::read_to_string(&args.table)
        .with_context(|| format!("{}: cannot read", args.table.display()))?;
    let table = PublishedTable::from_toml_str(&text)
        .map_err(|m| anyhow::anyhow!("{}: {m}", args.table.display()))?;
    let report = audit(&table);
    let contradictions: Vec<&str> = report["contradictions"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|c| c.as_str())
        .collect();
    println!("{}", table.table.title);
    for c in report["recomputed"].as_array().into_iter().flatten() {
        println!(
            "  recomputed {:<8} p = {:<10} mid-P = {:<10} adjusted = {}",
            c["name"].as_str().unwrap_or("?"),
            c["p"].as_f64().map_or("—".into(), |p| format!("{p:.3e}")),
            c["mid_p"]
                .as_f64()
                .map_or("—".into(), |p| format!("{p:.3e}")),
            c["adjusted"]
                .as_f64()
                .map_or("—".into(), |p| format!("{p:.3e}")),
        );
    }
    for n in report["notes"].as_array().into_iter().flatten() {
        println!("  note: {}", n.as_str().unwrap_or(""));
    }
    for c in &contradictions {
        println!("  CONTRADICTION: {c}");
    }
    println!(
        "{} checks, {} contradiction{}",
        report["checks"],
        contradictions.len(),
        if contradictions.len() == 1 { "" } else { "s" }
    );
    if let Some(out) = &args.out {
        write_json(out, &report)?;
    }
    Ok(contradictions.is_empty())
}
