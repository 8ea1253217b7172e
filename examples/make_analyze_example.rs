//! Writes `examples/analyze/{cells,scores}.csv` (20 seeds per task); then run
//! `aegis analyze --cells examples/analyze/cells.csv --scores examples/analyze/scores.csv --out analysis`.

#[path = "analyze/generate.rs"]
mod generate;

fn main() -> std::io::Result<()> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/analyze");
    let (cells, scores) = generate::tables(20);
    std::fs::write(dir.join("cells.csv"), cells)?;
    std::fs::write(dir.join("scores.csv"), scores)?;
    eprintln!("wrote {}/cells.csv and scores.csv", dir.display());
    Ok(())
}
