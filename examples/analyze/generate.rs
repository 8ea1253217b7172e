//! Generates `examples/analyze/{cells,scores,traces}.csv`: a synthetic rollout
//! set in the documented tables (design §10.1, §10.2, per-step traces), shaped like the paper's factorial
//! but drawn from keyed streams — it exercises the analysis, it is not a result.
//!
//! Each (task, seed) has a latent difficulty; A fails more on hard cells; B
//! recovers a share of A's failures where its (informative) probe fired; C and D
//! recover fewer; always_strong most. Regenerate with
//! `cargo run --example make_analyze_example`.

use aegis_streams::{Stream, StreamKey};

pub const TASKS: usize = 10;
pub const HORIZON: usize = 280;
pub const CHUNK: usize = 10;

/// One (task, seed, draw): the cell rows of every arm and A's step scores.
struct Rollout {
    a_fail: bool,
    risk: f64,
    b_fires: bool,
    b_strong: usize,
    /// `(arm, success, steps, strong_steps, fires, halted)`.
    rows: [(&'static str, bool, usize, usize, usize, bool); 8],
}

fn rollout(task_difficulty: f64, s: &mut Stream) -> Rollout {
    let difficulty = task_difficulty + 0.8 * s.next_normal();
    let p_fail = 1.0 / (1.0 + (-difficulty * 2.0).exp());
    let a_fail = s.next_open01() < p_fail;
    // The probe reads the latent difficulty with noise; B fires when it is high.
    let risk = difficulty + 0.7 * s.next_normal();
    let b_fires = risk > 0.2;
    let b = if a_fail {
        b_fires && s.next_open01() < 0.7
    } else {
        !(b_fires && s.next_open01() < 0.04)
    };
    let c = if a_fail {
        s.next_open01() < 0.3
    } else {
        s.next_open01() > 0.03
    };
    let d = if a_fail {
        s.next_open01() < 0.25
    } else {
        s.next_open01() > 0.03
    };
    let strong = if a_fail {
        s.next_open01() < 0.85
    } else {
        s.next_open01() > 0.02
    };
    let helm = if a_fail { s.next_open01() < 0.35 } else { true };
    let safe = !a_fail && !b_fires;
    let second = if a_fail {
        b_fires && s.next_open01() < 0.6
    } else {
        s.next_open01() > 0.04
    };
    let mut steps = |ok: bool| {
        if ok {
            120 + s.next_below(120) as usize
        } else {
            HORIZON
        }
    };
    let (na, nb, nc, nd, ns, nh, nf, n2) = (
        steps(!a_fail),
        steps(b),
        steps(c),
        steps(d),
        steps(strong),
        steps(helm),
        steps(safe),
        steps(second),
    );
    let b_strong = if b_fires {
        30 + 10 * s.next_below(6) as usize
    } else {
        0
    };
    let f = b_fires as usize;
    Rollout {
        a_fail,
        risk,
        b_fires,
        b_strong,
        rows: [
            ("A", !a_fail, na, 0, 0, false),
            ("B", b, nb, b_strong.min(nb), f, false),
            ("C", c, nc, b_strong.min(nc), f, false),
            ("D", d, nd, b_strong.min(nd), f, false),
            ("always_strong", strong, ns, ns, 0, false),
            ("helm", helm, nh, 0, f, false),
            ("safe", safe, nf, 0, f, b_fires),
            ("second_strong", second, n2, b_strong.min(n2), f, false),
        ],
    }
}

/// The generated tables.
pub struct Tables {
    /// design §10.1 cell table, with B rows at other α for the sweep.
    pub cells: String,
    /// design §10.2 step-score table (weak-only episodes).
    pub scores: String,
    /// Per-step traces of A and B on the three hardest tasks. first four seeds.
    pub traces: String,
}

/// The committed example: `seeds` seeds per task, one draw per cell.
#[allow(dead_code)] // used by the test, not by the example binary
pub fn tables(seeds: usize) -> Tables {
    tables_sized(seeds, seeds, 1)
}

/// The swept calibration levels besides the headline 0.10.
const SWEEP: [f64; 4] = [0.01, 0.05, 0.15, 0.20];

/// As [`tables`], with the step-score table over `score_seeds` seeds per task
/// (episodes of the weak-only collection run) and `draws` replicate draws of
/// every cell (draw 0 is the primary one; the others re-roll the outcome).
pub fn tables_sized(seeds: usize, score_seeds: usize, draws: u32) -> Tables {
    tables_with_traces(seeds, score_seeds, draws, false)
}

/// [`tables_sized`], with `all_traces` giving every arm of every cell its
/// per-step trace, as the runner's `traces.csv` does (for measuring how the
/// analysis scales), instead of A and B on a few cells.
pub fn tables_with_traces(
    seeds: usize,
    score_seeds: usize,
    draws: u32,
    all_traces: bool,
) -> Tables {
    assert!(
        !all_traces || score_seeds >= seeds,
        "every trace reads its cell's A scores: score_seeds must cover the seeds"
    );
    let with_draws = draws > 1;
    let mut cells = String::from(if with_draws {
        "task,seed,arm,draw,success,steps,horizon,strong_steps,fires,halted,alpha\n"
    } else {
        "task,seed,arm,success,steps,horizon,strong_steps,fires,halted,alpha\n"
    });
    let mut scores = String::from("task,episode,label,fraction,score,signal\n");
    let mut traces = String::from("task,seed,arm,step,score,strong,fire\n");
    for task in 0..TASKS {
        let task_name = format!("spatial_{task:02}");
        let task_difficulty = -1.2 + 0.25 * task as f64;
        for seed in 0..seeds.max(score_seeds) {
            for draw in 0..draws {
                let key = StreamKey::new("example-analyze")
                    .with_str(&task_name)
                    .with_u64(seed as u64);
                let mut s = if draw == 0 {
                    key.stream()
                } else {
                    key.with_u64(draw as u64).stream()
                };
                let r = rollout(task_difficulty, &mut s);
                if seed < seeds {
                    let draw_field = if with_draws {
                        format!("{draw},")
                    } else {
                        String::new()
                    };
                    for (arm, ok, n, strong, fires, halted) in r.rows {
                        cells.push_str(&format!(
                            "{task_name},{seed},{arm},{draw_field}{},{n},{HORIZON},{strong},{fires},{},\n",
                            ok as u8, halted as u8
                        ));
                    }
                    // B at the other calibration levels: a stricter α fires less.
                    if draw == 0 {
                        for alpha in SWEEP {
                            let threshold = 0.2 - 4.0 * (alpha - 0.10);
                            let fires = r.risk > threshold;
                            let ok = if r.a_fail {
                                fires && s.next_open01() < 0.7
                            } else {
                                s.next_open01() > 0.03
                            };
                            let n = if ok {
                                120 + s.next_below(120) as usize
                            } else {
                                HORIZON
                            };
                            let strong = if fires {
                                (30 + 10 * s.next_below(6) as usize).min(n)
                            } else {
                                0
                            };
                            cells.push_str(&format!(
                                "{task_name},{seed},B,{draw_field}{},{n},{HORIZON},{strong},{},0,{alpha}\n",
                                ok as u8, fires as u8
                            ));
                        }
                    }
                }
                if draw > 0 || seed >= score_seeds {
                    continue;
                }
                // Weak-only step scores of A's episode.
                let label = r.a_fail as u8;
                let mut probes = Vec::with_capacity(HORIZON / CHUNK);
                for c in 0..HORIZON / CHUNK {
                    let f = (c * CHUNK) as f64 / HORIZON as f64;
                    let probe = 1.0 / (1.0 + (-(r.risk + 0.6 * s.next_normal())).exp());
                    let delta = 0.08 * label as f64 + 0.5 * s.next_open01();
                    scores.push_str(&format!(
                        "{task_name},{seed},{label},{f:.6},{probe:.5},probe\n"
                    ));
                    scores.push_str(&format!(
                        "{task_name},{seed},{label},{f:.6},{delta:.5},chunk_delta\n"
                    ));
                    probes.push(probe);
                }
                // Per-step traces of A and B on a few cells (B fires at step 60),
                // or of every arm of every cell.
                let traced = if all_traces {
                    seed < seeds
                } else {
                    task >= TASKS - 3 && seed < 4 && seed < seeds
                };
                if traced {
                    for (arm, _, n, _, _, _) in r.rows.iter().take(if all_traces { 8 } else { 2 }) {
                        for t in 0..*n {
                            let is_b = *arm == "B" && r.b_fires;
                            let strong = is_b && (60..60 + r.b_strong).contains(&t);
                            let fire = is_b && t == 60;
                            traces.push_str(&format!(
                                "{task_name},{seed},{arm},{t},{:.5},{},{}\n",
                                probes[t / CHUNK],
                                strong as u8,
                                fire as u8
                            ));
                        }
                    }
                }
            }
        }
    }
    Tables {
        cells,
        scores,
        traces,
    }
}
