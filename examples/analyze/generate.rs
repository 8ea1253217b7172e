//! Generates `examples/analyze/{cells,scores}.csv`: a synthetic rollout set in
//! the documented tables (SPEC §10.1, §10.2), shaped like the paper's factorial
//! but drawn from keyed streams — it exercises the analysis, it is not a result.
//!
//! Each (task, seed) has a latent difficulty; A fails more on hard cells; B
//! recovers a share of A's failures where its (informative) probe fired; C and D
//! recover fewer; always_strong most. Regenerate with
//! `cargo run --example make_analyze_example`.

use aegis_streams::StreamKey;

pub const TASKS: usize = 10;
pub const HORIZON: usize = 280;
pub const CHUNK: usize = 10;

/// `(cells.csv, scores.csv)` for `seeds` seeds per task.
pub fn tables(seeds: usize) -> (String, String) {
    let mut cells = String::from("task,seed,arm,success,steps,horizon,strong_steps,fires,halted\n");
    let mut scores = String::from("task,episode,label,fraction,score,signal\n");
    for task in 0..TASKS {
        let task_name = format!("spatial_{task:02}");
        let task_difficulty = -1.2 + 0.25 * task as f64;
        for seed in 0..seeds {
            let mut s = StreamKey::new("example-analyze")
                .with_str(&task_name)
                .with_u64(seed as u64)
                .stream();
            let difficulty = task_difficulty + 0.8 * s.next_normal();
            let p_fail = 1.0 / (1.0 + (-difficulty * 2.0).exp());
            let u = s.next_open01();
            let a_fail = u < p_fail;
            // The probe reads the latent difficulty with noise; B fires when it is high.
            let risk = difficulty + 0.7 * s.next_normal();
            let b_fires = risk > 0.2;
            let recover = |share: f64, s: &mut aegis_streams::Stream| s.next_open01() < share;
            let b = if a_fail {
                b_fires && recover(0.7, &mut s)
            } else {
                !(b_fires && s.next_open01() < 0.04)
            };
            let c = if a_fail {
                recover(0.3, &mut s)
            } else {
                s.next_open01() > 0.03
            };
            let d = if a_fail {
                recover(0.25, &mut s)
            } else {
                s.next_open01() > 0.03
            };
            let strong = if a_fail {
                recover(0.85, &mut s)
            } else {
                s.next_open01() > 0.02
            };
            let helm = if a_fail { recover(0.35, &mut s) } else { true };
            let safe = !a_fail && !b_fires;
            let second = if a_fail {
                b_fires && recover(0.6, &mut s)
            } else {
                s.next_open01() > 0.04
            };
            let steps = |ok: bool, s: &mut aegis_streams::Stream| {
                if ok {
                    120 + s.next_below(120) as usize
                } else {
                    HORIZON
                }
            };
            let b_strong = if b_fires {
                30 + 10 * s.next_below(6) as usize
            } else {
                0
            };
            let rows: [(&str, bool, usize, usize, usize, bool); 8] = [
                ("A", !a_fail, steps(!a_fail, &mut s), 0, 0, false),
                ("B", b, steps(b, &mut s), b_strong, b_fires as usize, false),
                ("C", c, steps(c, &mut s), b_strong, b_fires as usize, false),
                ("D", d, steps(d, &mut s), b_strong, b_fires as usize, false),
                ("always_strong", strong, steps(strong, &mut s), 0, 0, false),
                (
                    "helm",
                    helm,
                    steps(helm, &mut s),
                    0,
                    b_fires as usize,
                    false,
                ),
                (
                    "safe",
                    safe,
                    steps(safe, &mut s),
                    0,
                    b_fires as usize,
                    b_fires,
                ),
                (
                    "second_strong",
                    second,
                    steps(second, &mut s),
                    b_strong,
                    b_fires as usize,
                    false,
                ),
            ];
            for (arm, ok, n, strong_steps, fires, halted) in rows {
                let strong_steps = if arm == "always_strong" {
                    n
                } else {
                    strong_steps.min(n)
                };
                cells.push_str(&format!(
                    "{task_name},{seed},{arm},{},{n},{HORIZON},{strong_steps},{fires},{}\n",
                    ok as u8, halted as u8
                ));
            }
            // Weak-only step scores of A's episode.
            for c in 0..HORIZON / CHUNK {
                let f = (c * CHUNK) as f64 / HORIZON as f64;
                let probe = 1.0 / (1.0 + (-(risk + 0.6 * s.next_normal())).exp());
                let delta = (0.3 * a_fail as u8 as f64 + 0.5 * s.next_open01()).max(0.0);
                scores.push_str(&format!(
                    "{task_name},{seed},{},{f:.6},{probe:.5},probe\n",
                    a_fail as u8
                ));
                scores.push_str(&format!(
                    "{task_name},{seed},{},{f:.6},{delta:.5},chunk_delta\n",
                    a_fail as u8
                ));
            }
        }
    }
    (cells, scores)
}
