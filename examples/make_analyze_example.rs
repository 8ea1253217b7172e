//! Writes `examples/analyze/{cells,scores,traces}.csv` (20 seeds per task); then run
//! `aegis analyze --cells examples/analyze/cells.csv --scores examples/analyze/scores.csv --out analysis`.
//!
//! `-- --seeds N --score-seeds M --draws K --out DIR` writes a larger set
//! elsewhere (the paper-size benchmark uses 70 seeds, 280 score seeds, 2 draws);
//! `--all-traces` gives every arm of every cell its per-step trace, as the
//! runner writes them (benches/analysis_memory.sh).

#[path = "analyze/generate.rs"]
mod generate;

fn main() -> std::io::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .map(|i| args[i + 1].clone())
    };
    let number =
        |name: &str, default: usize| flag(name).map_or(default, |v| v.parse().expect("a number"));
    let dir = flag("--out").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/analyze"),
        std::path::PathBuf::from,
    );
    std::fs::create_dir_all(&dir)?;
    let seeds = number("--seeds", 20);
    let t = generate::tables_with_traces(
        seeds,
        number("--score-seeds", seeds),
        number("--draws", 1) as u32,
        args.iter().any(|a| a == "--all-traces"),
    );
    std::fs::write(dir.join("cells.csv"), t.cells)?;
    std::fs::write(dir.join("scores.csv"), t.scores)?;
    std::fs::write(dir.join("traces.csv"), t.traces)?;
    eprintln!(
        "wrote {}/cells.csv, scores.csv and traces.csv",
        dir.display()
    );
    Ok(())
}
