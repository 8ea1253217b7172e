//! `aegis world train`: behaviour cloning of one shipped policy from scripted
//! demonstrations, written as safetensors with its config and training record.

use aegis_policy::recipes::{Network, Recipe};
use aegis_policy::saved;
use anyhow::{bail, Context, Result};
use serde_json::json;

use crate::world::{thread_count, Learned};

pub(crate) fn train(
    policy: Learned,
    out: &std::path::Path,
    quick: bool,
    steps: Option<usize>,
    threads: Option<usize>,
) -> Result<()> {
    let recipe = match policy {
        Learned::Weak => Recipe::Weak,
        Learned::Strong => Recipe::Strong,
        Learned::SecondStrong => Recipe::SecondStrong,
    };
    let threads = thread_count(threads)?;
    let spec = recipe.demos(quick);
    let mut tc = recipe.training(quick);
    if let Some(n) = steps {
        if n == 0 {
            bail!("--steps must be at least 1");
        }
        tc.steps = n;
    }
    let started = std::time::Instant::now();
    let episodes =
        spec.tasks.len() * spec.noise.len() * (spec.seeds.end - spec.seeds.start) as usize;
    let bar = indicatif::ProgressBar::new(episodes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "demonstrations {bar:30} {pos}/{len} episodes  ETA {eta}",
        )
        .expect("a valid template"),
    );
    let data = aegis_policy::demos::generate(&spec, threads, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let demo_seconds = started.elapsed().as_secs_f64();
    eprintln!(
        "{}: {} samples from {} episodes ({} solved by the driving expert) in {demo_seconds:.1} s",
        recipe.id(),
        data.len(),
        data.episodes.0,
        data.episodes.1
    );
    let bar = indicatif::ProgressBar::new(tc.steps as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "training {bar:30} {pos}/{len} steps  {msg}  ETA {eta}",
        )
        .expect("a valid template"),
    );
    let mut losses: Vec<(usize, f32)> = Vec::new();
    let mut progress = |step: usize, loss: f32| {
        bar.set_position(step as u64);
        bar.set_message(format!("loss {loss:.4}"));
        losses.push((step, loss));
    };
    let (weights, network, loss) = match recipe.network() {
        Network::Flow(c) => {
            let (_, w, c, l) = aegis_policy::train::train_flow(c, &data, &tc, &mut progress)?;
            (w, Network::Flow(c), l)
        }
        Network::Regress(c) => {
            let (_, w, c, l) = aegis_policy::train::train_regress(c, &data, &tc, &mut progress)?;
            (w, Network::Regress(c), l)
        }
    };
    bar.finish_and_clear();
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    aegis_fs::write_atomic(&out.join(saved::WEIGHTS), &weights)?;
    aegis_fs::write_atomic(
        &out.join(saved::CONFIG),
        saved::config_json(&network).as_bytes(),
    )?;
    let report = json!({
        "policy": recipe.id(),
        "quick": quick,
        "demonstrations": {
            "tasks": spec.tasks,
            "seeds": [spec.seeds.start, spec.seeds.end],
            "noise": spec.noise,
            "stride": spec.stride,
            "episodes": data.episodes.0,
            "solved": data.episodes.1,
            "samples": data.len(),
        },
        "training": {
            "steps": tc.steps,
            "batch": tc.batch,
            "lr": tc.lr,
            "weight_decay": tc.weight_decay,
            "seed": tc.seed,
            "losses": losses,
            "final_loss": loss,
        },
        "seconds": started.elapsed().as_secs_f64(),
    });
    crate::output::write_json(&out.join("train.json"), &report)?;
    eprintln!(
        "{}: final loss {loss:.4} after {} steps, {:.1} s in all",
        recipe.id(),
        tc.steps,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
