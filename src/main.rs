//! `aegis`: the command-line front end of AEGIS.

mod analyze;
mod audit;
mod calibrate;
mod csv_table;
mod output;
mod replay;
mod world;
mod world_study;

use clap::{Parser, Subcommand};

/// AEGIS — a runtime backup reflex for robot policies.
///
/// A probe reads a weak policy's own activations; when it predicts failure, a
/// gate hands control to a stronger policy for the chunks that need it. These
/// commands calibrate the gate's conformal thresholds from logged scores,
/// replay its decisions on logged traces, and analyse rollout sets.
#[derive(Parser, Debug)]
#[command(name = "aegis", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    Analyze(analyze::AnalyzeArgs),
    Audit(audit::AuditArgs),
    Calibrate(calibrate::CalibrateArgs),
    /// The runtime gate, offline.
    #[command(subcommand)]
    Gate(GateCommand),
    /// The embedded default world: list tasks, run and render episodes, evaluate.
    #[command(subcommand)]
    World(world::WorldCommand),
}

#[derive(Subcommand, Debug)]
enum GateCommand {
    Replay(replay::ReplayArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Analyze(args) => analyze::run(args),
        Command::Audit(args) => match audit::run(args) {
            Ok(true) => Ok(()),
            Ok(false) => std::process::exit(audit::CONTRADICTIONS_FOUND),
            Err(e) => Err(e),
        },
        Command::Calibrate(args) => calibrate::run(args),
        Command::Gate(GateCommand::Replay(args)) => replay::run(args),
        Command::World(command) => world::run(command),
    };
    if let Err(e) = result {
        eprintln!("aegis: error: {e:#}");
        std::process::exit(1);
    }
}
