//! `aegis`: the command-line front end of AEGIS.

mod analyze;
mod audit;
mod calibrate;
mod output;
mod protocol_cli;
mod replay;
mod serve;
mod world;
mod world_study;
mod world_train;

use clap::{Parser, Subcommand};

/// mimalloc for the whole command line (Cargo.toml says why). It also keeps
/// the large buffers candle frees for the next tensor, which the binary once
/// asked of glibc's malloc through `mallopt` (BENCHMARKS.md, "Lockstep
/// batches"). Allocation never reaches a result: the logs are the same bytes
/// with either allocator.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// AEGIS — a runtime backup reflex for robot policies.
///
/// A probe reads a weak policy's own activations; when it predicts failure, a
/// gate hands control to a stronger policy for the chunks that need it. These
/// commands run the experiment that tests whether this helps, and the gate's
/// parts on their own:
///
/// - the protocol on a run directory: `run` (every phase, then the report), or
///   its phases `pilot`, `collect`, `probe train`, `calibrate --run`,
///   `prereg freeze`, `main`, and `merge` for shards; `demo` runs it all on the
///   embedded world in minutes;
/// - the analysis of any rollout set: `analyze` (the pre-registered statistics
///   and the report) and `audit` (a published table checked against itself);
/// - the gate offline: `calibrate` (conformal thresholds from logged scores)
///   and `gate replay` (its decisions on a logged trace);
/// - the embedded world: `world list`, `rollout`, `eval`, `study`, `train`;
/// - deployment: `serve`, the gate behind openpi's policy-server protocol.
///
/// `aegis COMMAND --help` explains each; docs/protocol.md explains the run.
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
    /// Protocol phase 1: weak-only pilot rollouts; fixes the difficulty strata and the base rate.
    Pilot(protocol_cli::RunArgs),
    /// Protocol phase 2: weak-only rollouts with the weak policy's tapped layer logged.
    Collect(protocol_cli::RunArgs),
    /// Protocol phase 3: the failure probe.
    #[command(subcommand)]
    Probe(protocol_cli::ProbeCommand),
    /// Protocol phase 5: the pre-registration.
    #[command(subcommand)]
    Prereg(protocol_cli::PreregCommand),
    /// Protocol phase 6: the factorial of arms (A, B, C, D, always_strong, helm, safe, second_strong, placebo).
    Main(protocol_cli::MainArgs),
    /// Every phase in order (pilot, collect, probe train, calibrate, prereg freeze, main), then the analysis and report.
    Run(protocol_cli::RunAllArgs),
    /// Combine shard run directories into one (same configuration and plan required).
    Merge(protocol_cli::MergeArgs),
    /// The whole protocol on the embedded world with a reduced grid (ten tasks, fewer seeds), ending in the report.
    Demo(protocol_cli::DemoArgs),
    /// The runtime gate, offline.
    #[command(subcommand)]
    Gate(GateCommand),
    /// The embedded default world: list tasks, run and render episodes, evaluate.
    #[command(subcommand)]
    World(world::WorldCommand),
    /// Serve a weak policy backed up by a strong one where the gate fires, as an openpi policy server.
    Serve(serve::ServeArgs),
}

#[derive(Subcommand, Debug)]
enum GateCommand {
    Replay(replay::ReplayArgs),
}

fn main() {
    // A closed pipe (`aegis world list --json | head -c 400`) ends the process
    // quietly, as it does for any Unix tool, instead of a panic in `println!`:
    // restore the default SIGPIPE action, which the Rust runtime sets to ignore.
    #[cfg(unix)]
    // SAFETY: called first thing in main, before any other thread exists;
    // SIG_DFL is a valid handler for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Episodes run in parallel on our own worker threads; candle's thread pool
    // inside each small forward pass only adds contention (measured: the demo
    // takes 1.5x as long with it). Results are identical either way.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let cli = Cli::parse();
    // The main thread's candle kernels (the probe build, training) run inline
    // in a one-thread rayon pool, as each runner worker's do.
    let result = aegis_jobs::in_own_pool(|| dispatch(cli.command));
    if let Err(e) = result {
        eprintln!("aegis: error: {e:#}");
        std::process::exit(1);
    }
}

fn dispatch(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Analyze(args) => analyze::run(args),
        Command::Audit(args) => match audit::run(args) {
            Ok(true) => Ok(()),
            Ok(false) => std::process::exit(audit::CONTRADICTIONS_FOUND),
            Err(e) => Err(e),
        },
        Command::Calibrate(args) => calibrate::run(args),
        Command::Pilot(args) => protocol_cli::pilot(args),
        Command::Collect(args) => protocol_cli::collect(args),
        Command::Probe(c) => protocol_cli::probe(c),
        Command::Prereg(c) => protocol_cli::prereg(c),
        Command::Main(args) => protocol_cli::main_phase(args),
        Command::Run(args) => protocol_cli::run_all(args),
        Command::Merge(args) => protocol_cli::merge(args),
        Command::Demo(args) => protocol_cli::demo(args),
        Command::Gate(GateCommand::Replay(args)) => replay::run(args),
        Command::World(command) => world::run(command),
        Command::Serve(args) => serve::run(args),
    }
}
