//! Generates `examples/analyze/{cells,scores}.csv`: a synthetic rollout set in
//! the documented tables (SPEC §10.1, §10.2), shaped like the paper's factorial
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

/// `(cells.csv, scores.csv)` for `seeds` seeds per task, one draw per cell.
#[allow(dead_code)] // used by the test, not by the example binary
pub fn tables(seeds: usize) -> (String, String) {
    tables_sized(seeds, seeds, 1)
}

/// One (task, seed, draw): the cell rows of every arm and A's step scores.
struct Rollout {
    a_fail: bool,
    risk: f64,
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

/// As [`tables`], with the step-score table over `score_seeds` seeds per task
/// (episodes of the weak-only collection run) and `draws` replicate draws of
/// every cell (draw 0 is the primary one; the others re-roll the outcome).
pub fn tables_sized(seeds: usize, score_seeds: usize, draws: u32) -> (String, String) {
    let with_draws = draws > 1;
    let mut cells = String::from(if with_draws {
        "task,seed,arm,draw,success,steps,horizon,strong_steps,fires,halted\n"
    } else {
        "task,seed,arm,success,steps,horizon,strong_steps,fires,halted\n"
    });
    let mut scores = String::from("task,episode,label,fraction,score,signal\n");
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
                    for (arm, ok, n, strong, fires, halted) in r.rows {
                        let draw_field = if with_draws {
                            format!("{draw},")
                        } else {
                            String::new()
                        };
                        cells.push_str(&format!(
                            "{task_name},{seed},{arm},{draw_field}{},{n},{HORIZON},{strong},{fires},{}\n",
                            ok as u8, halted as u8
                        ));
                    }
                }
                if draw > 0 || seed >= score_seeds {
                    continue;
                }
                // Weak-only step scores of A's episode.
                let label = r.a_fail as u8;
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
                }
            }
        }
    }
    (cells, scores)
}
