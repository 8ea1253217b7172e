//! A phase's runner threads: each loads its backends and runs a driver
//! (crate::driver) over the groups of owed episodes it takes from the queue.

use super::schedule::{never_fire, owed_path, Owed, PhasePlan};
use super::writer::{Finished, LogQueue};
use super::*;
use crate::backend::{Backends, World};

/// What every runner thread of a phase reads.
pub(super) struct PhaseShared<'a> {
    pub(super) run: &'a RunDir,
    pub(super) plan: &'a PhasePlan<'a>,
    pub(super) todo: &'a [&'a Owed],
    pub(super) groups: crate::driver::Groups,
    pub(super) gates: &'a BTreeMap<(u64, String, usize), Gate>,
    pub(super) costs: &'a crate::config::CostSettings,
    pub(super) dir: &'a Path,
    pub(super) draw: u64,
    /// The arms of a cell share their passes and world steps.
    pub(super) share: bool,
    pub(super) progress: &'a dyn Progress,
    pub(super) stop: std::sync::atomic::AtomicBool,
}

/// What one runner thread did.
#[derive(Default)]
pub(super) struct ThreadOutcome {
    /// Per episode: its arm's key in `timing.json` and its wall seconds.
    pub(super) times: Vec<(String, f64)>,
    /// Summed per arm key (the phase's total).
    pub(super) timing: BTreeMap<String, (u64, f64)>,
    pub(super) counts: episode::PassCounts,
    pub(super) calls: crate::driver::Calls,
    /// Wall seconds from the thread's first episode to its last, its
    /// backends and worlds already started (the phase: the longest thread's).
    pub(super) driving: f64,
}

/// One runner thread: its backends (thread 0's already loaded), a driver
/// with `slots` episodes in flight, the groups it takes from the queue.
pub(super) fn drive_thread(
    shared: &PhaseShared<'_>,
    thread: usize,
    loaded: Option<Backends>,
    slots: usize,
    logs: LogQueue,
) -> Result<ThreadOutcome> {
    let backends = match loaded {
        Some(b) => b,
        None => shared.run.backends(thread)?,
    };
    let Backends {
        world,
        mut actors,
        worker,
        ..
    } = backends;
    // The other worlds start side by side: a LIBERO world is a worker
    // process that takes seconds to build its scene.
    let lanes: Vec<Result<World>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (1..slots)
            .map(|lane| scope.spawn(move || shared.run.world(thread, lane, None)))
            .collect();
        episode::joined(
            handles,
            &format!("starting a world of runner thread {thread}"),
        )
    });
    let mut worlds = vec![world];
    for lane in lanes {
        worlds.push(lane?);
    }
    let restarts = shared.run.config.workers.restarts;
    let share = shared.share;
    let mut driver = crate::driver::Driver::new(worlds, &mut actors, worker, restarts, share)
        .overlapping(shared.run.config.workers.overlap);
    let mut host = PhaseHost {
        shared,
        times: Vec::new(),
        logs,
    };
    let started = std::time::Instant::now();
    driver.run(&mut host)?;
    Ok(ThreadOutcome {
        times: host.times,
        timing: BTreeMap::new(),
        counts: driver.take_counts(),
        calls: driver.calls,
        driving: started.elapsed().as_secs_f64(),
    })
}

/// A runner thread's side of the driver: the phase's jobs and where their logs go.
struct PhaseHost<'s, 'a> {
    shared: &'s PhaseShared<'a>,
    times: Vec<(String, f64)>,
    /// The phase's log writer (super::writer), which counts the progress.
    logs: LogQueue,
}

impl<'a> crate::driver::Host<'a> for PhaseHost<'_, 'a> {
    fn groups(&self) -> Option<&crate::driver::Groups> {
        // Set when a runner thread or the log writer failed.
        if self.shared.stop.load(std::sync::atomic::Ordering::SeqCst) {
            return None;
        }
        Some(&self.shared.groups)
    }

    fn job(&self, index: usize) -> Result<Job<'a>> {
        let s = self.shared;
        let (run, plan) = (s.run, s.plan);
        let o = s.todo[index];
        let spec: &TaskEntry = &run.catalog.tasks()[o.task];
        let horizon = crate::config::horizon(&run.config, spec);
        let stratum: &'a str = plan.strata.get(&spec.name).map_or("", |x| x.as_str());
        let gates: &'a BTreeMap<(u64, String, usize), Gate> = s.gates;
        let gate: &'a Gate = &gates[&(o.alpha.to_bits(), stratum.to_string(), horizon)];
        let line = crate::arms::Timeline::new(
            horizon,
            run.config.gate.chunk,
            gate.t_min(),
            run.config.gate.hold,
        );
        let control = Control::for_cell(
            o.arm,
            &spec.name,
            o.seed,
            s.draw,
            &line,
            plan.reductions.get(&o.alpha.to_bits()).copied(),
            plan.placebo,
            run.config.arms.r_max,
        )
        .map_err(RunnerError::Order)?;
        Ok(Job {
            phase: plan.phase,
            task: o.task,
            seed: o.seed,
            draw: s.draw,
            arm: o.arm,
            alpha: o.alpha,
            sweep: o.sweep,
            stratum,
            gate,
            probe: plan.probe,
            layer: Some(&run.config.probe.layer),
            pooling: plan.pooling,
            record_features: plan.record_features,
            mad_samples: if plan.phase == "main" {
                run.config.signals.mad_samples
            } else {
                0
            },
            stac_m: run.config.signals.stac_m,
            costs: s.costs,
            control,
        })
    }

    fn done(&mut self, index: usize, log: EpisodeLog, seconds: f64) -> Result<()> {
        let s = self.shared;
        let o = s.todo[index];
        let path = owed_path(s.dir, &s.run.catalog, o, s.draw);
        let bytes = log
            .to_npz()
            .map_err(|e| aegis_formats::FormatError::io(&path, e))?;
        self.logs.send(Finished { path, bytes })?;
        let arm_key = if o.sweep {
            format!("{} (alpha sweep)", o.arm.as_str())
        } else {
            o.arm.as_str().to_string()
        };
        self.times.push((arm_key, seconds));
        Ok(())
    }

    fn note(&self, message: &str) {
        self.shared.progress.note(message);
    }

    fn describe(&self, index: usize) -> String {
        let s = self.shared;
        let o = s.todo[index];
        format!(
            "{} episode of arm {} on {} seed {} (draw {})",
            s.plan.phase,
            o.arm.as_str(),
            s.run.catalog.tasks()[o.task].name,
            o.seed,
            s.draw
        )
    }
}

/// Every gate the owed episodes need: one per α, stratum and horizon.
pub(super) fn build_gates(
    run: &RunDir,
    plan: &PhasePlan<'_>,
    todo: &[&Owed],
    costs: &crate::config::CostSettings,
) -> Result<BTreeMap<(u64, String, usize), Gate>> {
    let mut gates = BTreeMap::new();
    for o in todo {
        let spec: &TaskEntry = &run.catalog.tasks()[o.task];
        let horizon = crate::config::horizon(&run.config, spec);
        let stratum = plan.strata.get(&spec.name).cloned().unwrap_or_default();
        let key = (o.alpha.to_bits(), stratum.clone(), horizon);
        if gates.contains_key(&key) {
            continue;
        }
        let table = match plan.calibrations.get(&o.alpha.to_bits()) {
            // A stratum with no calibration scores at all uses the shared table.
            Some(c) => c
                .strata()
                .get(&stratum)
                .map_or(c.shared(), |s| &s.table)
                .clone(),
            None => never_fire(run.config.gate.bins)?,
        };
        gates.insert(key, Gate::new(run.gate_config(horizon, costs), table)?);
    }
    Ok(gates)
}
