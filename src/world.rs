//! `aegis world …`: the embedded default world.

use aegis_world::suite::Suite;
use anyhow::Result;
use serde_json::json;

/// The embedded tabletop world (the task suite; the physics scene is in progress).
#[derive(clap::Subcommand, Debug)]
pub enum WorldCommand {
    /// List the tasks: id, instruction and horizon.
    List {
        /// Print JSON (`[{"id","name","instruction","horizon","relation"}]`).
        #[arg(long)]
        json: bool,
    },
}

pub fn run(command: WorldCommand) -> Result<()> {
    match command {
        WorldCommand::List { json } => {
            let suite = Suite::libero_spatial();
            if json {
                let tasks: Vec<_> = suite
                    .tasks()
                    .iter()
                    .map(|t| {
                        json!({
                            "id": t.id,
                            "name": t.name,
                            "instruction": t.instruction,
                            "horizon": t.horizon,
                            "relation": t.relation,
                        })
                    })
                    .collect();
                println!("{}", serde_json::to_string_pretty(&tasks)?);
            } else {
                println!("{:>2}  {:>7}  instruction", "id", "horizon");
                for t in suite.tasks() {
                    println!("{:>2}  {:>7}  {}", t.id, t.horizon, t.instruction);
                }
            }
            Ok(())
        }
    }
}
