//! Writes `examples/replay/{calibration.csv,trace.csv}`; then run
//! `aegis calibrate --scores examples/replay/calibration.csv --out examples/replay/thresholds.json`.

#[path = "replay/generate.rs"]
mod generate;

fn main() -> std::io::Result<()> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/replay");
    std::fs::write(dir.join("calibration.csv"), generate::calibration_csv())?;
    std::fs::write(dir.join("trace.csv"), generate::trace_csv())?;
    eprintln!("wrote {}/calibration.csv and trace.csv", dir.display());
    Ok(())
}
