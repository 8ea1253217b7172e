//! A deployer's control loop around a weak policy, with the gate deciding at
//! every chunk boundary whether the strong policy's chunk runs instead.
//!
//! ```sh
//! cargo run --release -p aegis-gate --example control_loop
//! ```
//!
//! It loads the golden probe and thresholds of `docs/fixtures` (replace them
//! with your `aegis probe train` / `aegis calibrate` outputs); the "policies"
//! here are stand-ins that show where your own calls go.

use std::path::PathBuf;

use aegis_gate::{Event, GateConfig, Mode, Reflex, ReflexEpisode};

/// Your controller: it owns the gate and the episode state side by side.
struct Controller {
    reflex: Reflex,
    episode: ReflexEpisode,
}

impl Controller {
    fn reset(&mut self) -> aegis_gate::Result<()> {
        self.episode = self.reflex.episode(None)?;
        Ok(())
    }
}

/// A stand-in for the weak policy: it predicts a chunk of P = 50 actions and,
/// through its tap, hands over ten captures of `[50 × d]` (one per flow step).
/// Its activations drift after step 120, as if the episode were going wrong.
fn weak_policy(step: usize, d: usize, tap: &mut dyn FnMut(&[f32], usize)) -> Vec<[f32; 7]> {
    let drift = if step >= 120 { 1.5 } else { 0.0 };
    for k in 0..10 {
        let capture: Vec<f32> = (0..50 * d)
            .map(|i| (((i * 31 + k * 17 + step) % 97) as f32 / 97.0 - 0.5) + drift)
            .collect();
        tap(&capture, 50);
    }
    vec![[0.0; 7]; 50]
}

/// A stand-in for the strong policy.
fn strong_policy(_step: usize) -> Vec<[f32; 7]> {
    vec![[0.0; 7]; 50]
}

fn main() -> aegis_gate::Result<()> {
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/fixtures");
    let reflex = Reflex::load(
        fixtures.join("probe.safetensors"),
        fixtures.join("thresholds.json"),
        GateConfig::for_horizon(280), // LIBERO-Spatial: T = 280, H = 10, k = 3
    )?;
    let d = reflex.probe().dim();
    let episode = reflex.episode(None)?;
    let mut controller = Controller { reflex, episode };
    controller.reset()?;
    println!(
        "probe on {} (d = {d}); t_min = {}, K_max = {}",
        controller.reflex.probe().meta().tap,
        controller.episode.gate().t_min(),
        controller.episode.gate().k_max()
    );
    while !controller.episode.is_over() {
        let t = controller.episode.next_step();
        // 1. The weak policy predicts its chunk; the tap feeds the gate.
        let mut tap_error = None;
        let weak_chunk = weak_policy(t, d, &mut |capture, positions| {
            if let Err(e) = controller.episode.on_capture(capture, positions, d) {
                tap_error.get_or_insert(e);
            }
        });
        if let Some(e) = tap_error {
            return Err(e);
        }
        // 2. The gate decides whose chunk runs from step t.
        let decision = controller.episode.at_boundary(t)?;
        let chunk = match decision.mode {
            Mode::Weak => weak_chunk,
            Mode::Strong => strong_policy(t),
        };
        // 3. Execute the first H actions of `chunk` on the robot here.
        let _executed = &chunk[..10];
        if let Some(event) = decision.event {
            println!(
                "step {t:>3}: score {:.3} (upper {}, lower {}) → {} ({})",
                decision.score,
                decision.upper,
                decision.lower,
                event.as_str(),
                decision.mode.as_str()
            );
            if event == Event::Halt {
                break;
            }
        }
    }
    let s = controller.episode.summary();
    println!(
        "{} boundaries, {} fire(s), {} of {} steps by the strong policy (duty cycle {:.2}), compute {:.2}",
        s.chunks,
        s.fires,
        s.strong_steps,
        s.executed_steps,
        s.duty_cycle(),
        s.compute
    );
    Ok(())
}
