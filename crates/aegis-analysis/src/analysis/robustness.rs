//! Replicate robustness (design §6): when cells carry several draws, the
//! primary gaps over redraws of one draw index per cell, shared by the arms
//! of a cell so that the CRN pairing holds; where a cell's arms carry
//! different draw indices, one index per contrast from those its arms share.

use std::collections::BTreeMap;

use super::AnalysisConfig;
use crate::cells::{Arm, CellTable};
use crate::resample::{quantile_sorted, stream};
use crate::summary::{
    Histogram, RobustContrast, Robustness, RobustnessNoReplicates, RobustnessRedrawn,
};

/// The robustness block: the redrawn primary gaps when some cell carries
/// more than one draw, otherwise a note that there was nothing to redraw.
pub(super) fn robustness(table: &CellTable, cfg: &AnalysisConfig) -> Robustness {
    if table.has_replicates() {
        Robustness::Redrawn(redrawn(table, cfg))
    } else {
        Robustness::NoReplicates(RobustnessNoReplicates {
            redraws: 0,
            unaligned_cells: aligned_cells(table).iter().filter(|a| !**a).count() as u64,
            why: "no cell carries more than one draw".into(),
        })
    }
}

/// The arms a robustness redraw picks draws of.
const ROBUST_ARMS: [Arm; 4] = [Arm::A, Arm::B, Arm::C, Arm::D];

/// Per pairing unit: whether the arms of [`ROBUST_ARMS`] that ran on it carry
/// the same set of draw indices ("line up"), so that one draw index picked for
/// the cell names a CRN-paired episode of every arm.
fn aligned_cells(table: &CellTable) -> Vec<bool> {
    table
        .by_key
        .values()
        .map(|m| {
            let mut sets = ROBUST_ARMS
                .iter()
                .filter_map(|a| m.get(a))
                .filter(|d| !d.is_empty());
            match sets.next() {
                None => true,
                Some(first) => sets.all(|d| d.keys().eq(first.keys())),
            }
        })
        .collect()
}

/// The draw choices of one redraw that every arm of a cell shares.
struct SharedPicks {
    /// One bit per cell: set picks the second of two draws (aligned cells only
    /// read it; one-draw cells ignore it).
    word: Vec<u64>,
    /// Aligned cells with more than two draws: the number of draws.
    many: Vec<u32>,
    /// This redraw's position among the draws of each cell of `many`.
    pick: Vec<u32>,
}

impl SharedPicks {
    fn new(words: usize, many: Vec<u32>) -> SharedPicks {
        let pick = vec![0; many.len()];
        SharedPicks {
            word: vec![0; words],
            many,
            pick,
        }
    }

    fn redraw(&mut self, s: &mut aegis_streams::Stream) {
        for w in &mut self.word {
            *w = rand_core::RngCore::next_u64(s);
        }
        for (p, &m) in self.pick.iter_mut().zip(&self.many) {
            *p = s.next_below_u32(m);
        }
    }
}

/// One arm's draws over the aligned pairing units, as bit planes of 64 cells
/// a word: a redraw picks every two-draw cell's draw with one random bit, so a
/// redraw of 700 cells costs eleven random words and a few word operations
/// instead of a branch per cell. The bit comes from the word shared by every
/// arm of the cell ([`SharedPicks`]). Cells whose arms carry different draw
/// indices are left out of the planes and redrawn per contrast
/// ([`Unaligned`]).
struct DrawPlanes {
    /// Bit set where the arm ran on the cell.
    present: Vec<u64>,
    /// Success of draw 0 (of the only draw, for one-draw cells).
    first: Vec<u64>,
    /// Success of draw 1 (equal to `first` for one-draw cells).
    second: Vec<u64>,
    /// Aligned cells with more than two draws: (cell, index into the shared
    /// picks, the draws' successes).
    many_shared: Vec<(usize, usize, Vec<bool>)>,
}

impl DrawPlanes {
    /// `shared_index[i]` is cell `i`'s position in the shared many-draw picks.
    fn new(
        table: &CellTable,
        arm: Arm,
        aligned: &[bool],
        shared_index: &[Option<usize>],
    ) -> DrawPlanes {
        let words = table.by_key.len().div_ceil(64);
        let mut planes = DrawPlanes {
            present: vec![0; words],
            first: vec![0; words],
            second: vec![0; words],
            many_shared: Vec::new(),
        };
        for (i, m) in table.by_key.values().enumerate() {
            let Some(draws) = m.get(&arm).filter(|d| !d.is_empty() && aligned[i]) else {
                continue;
            };
            let (w, bit) = (i / 64, 1u64 << (i % 64));
            planes.present[w] |= bit;
            let s: Vec<bool> = draws.values().map(|c| c.success).collect();
            if s.len() <= 2 {
                if s[0] {
                    planes.first[w] |= bit;
                }
                if s[s.len() - 1] {
                    planes.second[w] |= bit;
                }
            } else {
                planes.many_shared.push((
                    i,
                    shared_index[i].expect("an aligned many-draw cell has a shared pick"),
                    s,
                ));
            }
        }
        planes
    }

    /// Successes of one redraw (bits outside `present` are 0).
    fn redraw(&self, shared: &SharedPicks, out: &mut [u64]) {
        for (w, o) in out.iter_mut().enumerate() {
            let r = shared.word[w];
            *o = (r & self.second[w]) | (!r & self.first[w]);
        }
        let mut set = |i: usize, ok: bool| {
            let (w, bit) = (i / 64, 1u64 << (i % 64));
            if ok {
                out[w] |= bit;
            } else {
                out[w] &= !bit;
            }
        };
        for (i, k, d) in &self.many_shared {
            set(*i, d[shared.pick[*k] as usize]);
        }
    }
}

/// The cells whose arms carry different draw indices, redrawn per contrast:
/// for B against X, one index drawn uniformly from the indices that A, B and
/// X all carry on the cell, so every contrast compares CRN-paired episodes.
/// A cell where they share none is left out of that contrast. The shared
/// indices are found once, not per redraw.
struct Unaligned {
    /// Per contrast's other arm: per cell where A, B and X share an index,
    /// the `(A, B, X)` successes at each shared index.
    by_other: BTreeMap<Arm, Vec<Shared>>,
}

/// One unaligned cell's `(A, B, X)` successes at each draw index the three share.
type Shared = Vec<(bool, bool, bool)>;

impl Unaligned {
    fn new(table: &CellTable, aligned: &[bool], others: &[Arm]) -> Unaligned {
        let mut by_other: BTreeMap<Arm, Vec<Shared>> = BTreeMap::new();
        for (m, _) in table.by_key.values().zip(aligned).filter(|(_, al)| !**al) {
            for &other in others {
                let (Some(a), Some(b), Some(x)) = (m.get(&Arm::A), m.get(&Arm::B), m.get(&other))
                else {
                    continue;
                };
                let shared: Shared = b
                    .iter()
                    .filter_map(|(k, cb)| Some((a.get(k)?.success, cb.success, x.get(k)?.success)))
                    .collect();
                if !shared.is_empty() {
                    by_other.entry(other).or_default().push(shared);
                }
            }
        }
        Unaligned { by_other }
    }

    /// `(pairs, B's wins − X's wins)` of one redraw of B against `other`: on
    /// every cell for X = A (the net benefit), on the A-failing ones otherwise.
    fn redraw(&self, s: &mut aegis_streams::Stream, other: Arm) -> (i64, i64) {
        let (mut n, mut net) = (0i64, 0i64);
        for shared in self.by_other.get(&other).into_iter().flatten() {
            let (sa, sb, sx) = shared[s.next_below_u32(shared.len() as u32) as usize];
            if other != Arm::A && sa {
                continue;
            }
            n += 1;
            net += sb as i64 - sx as i64;
        }
        (n, net)
    }
}

/// Redraws one available draw index per cell, shared by every arm of the cell
/// where their draws line up (so the CRN pairing holds), independently per arm
/// where they do not, and rebuilds the primary gaps: A's draw fixes the
/// A-failing pool, then B's and the other arm's draws on it.
fn redrawn(table: &CellTable, cfg: &AnalysisConfig) -> RobustnessRedrawn {
    let arms = table.arms();
    let aligned = aligned_cells(table);
    let unaligned = aligned.iter().filter(|a| !**a).count();
    // Aligned cells with more than two draws share one drawn position.
    let mut many = Vec::new();
    let shared_index: Vec<Option<usize>> = table
        .by_key
        .values()
        .zip(&aligned)
        .map(|(m, &al)| {
            let n = ROBUST_ARMS
                .iter()
                .filter_map(|a| m.get(a))
                .map(|d| d.len())
                .max()
                .unwrap_or(0);
            (al && n > 2).then(|| {
                many.push(n as u32);
                many.len() - 1
            })
        })
        .collect();
    let planes = |arm| DrawPlanes::new(table, arm, &aligned, &shared_index);
    let a = planes(Arm::A);
    let b = planes(Arm::B);
    let others: Vec<(Arm, DrawPlanes)> = [Arm::A, Arm::C, Arm::D]
        .into_iter()
        .filter(|arm| arms.contains(arm) && arms.contains(&Arm::B))
        .map(|arm| (arm, planes(arm)))
        .collect();
    let words = a.present.len();
    let other_arms: Vec<Arm> = others.iter().map(|(arm, _)| *arm).collect();
    let unaligned_cells = Unaligned::new(table, &aligned, &other_arms);
    let mut shared = SharedPicks::new(words, many);
    let mut s = stream(cfg.seed, "robustness");
    let mut gaps: BTreeMap<Arm, Vec<f64>> = BTreeMap::new();
    let (mut a_won, mut pool, mut b_won, mut o_won) = (
        vec![0u64; words],
        vec![0u64; words],
        vec![0u64; words],
        vec![0u64; words],
    );
    for _ in 0..cfg.redraws {
        shared.redraw(&mut s);
        a.redraw(&shared, &mut a_won);
        for w in 0..words {
            // The A-failing pool, restricted to cells where B ran.
            pool[w] = a.present[w] & !a_won[w] & b.present[w];
        }
        // One draw of B per cell per redraw, shared by every contrast.
        b.redraw(&shared, &mut b_won);
        for (other, planes) in &others {
            let (mut n, mut net) = unaligned_cells.redraw(&mut s, *other);
            if *other == Arm::A {
                // B>A is the net benefit over every cell where both ran.
                for w in 0..words {
                    let both = a.present[w] & b.present[w];
                    n += both.count_ones() as i64;
                    net += (both & b_won[w] & !a_won[w]).count_ones() as i64
                        - (both & a_won[w] & !b_won[w]).count_ones() as i64;
                }
            } else {
                planes.redraw(&shared, &mut o_won);
                for w in 0..words {
                    let both = pool[w] & planes.present[w];
                    n += both.count_ones() as i64;
                    net += (both & b_won[w]).count_ones() as i64
                        - (both & o_won[w]).count_ones() as i64;
                }
            }
            if n > 0 {
                gaps.entry(*other).or_default().push(net as f64 / n as f64);
            }
        }
    }
    let mut contrasts = BTreeMap::new();
    for (other, mut g) in gaps {
        g.sort_by(f64::total_cmp);
        let share = g.iter().filter(|x| **x > 0.0).count() as f64 / g.len() as f64;
        // A 20-bin histogram for the report's distribution figure.
        let (lo, hi) = (g[0], g[g.len() - 1]);
        let width = if hi > lo { (hi - lo) / 20.0 } else { 1.0 };
        let mut counts = vec![0u64; 20];
        for x in &g {
            counts[(((x - lo) / width) as usize).min(19)] += 1;
        }
        contrasts.insert(
            format!("B>{}", other.as_str()),
            RobustContrast {
                histogram: Histogram { counts, lo, width },
                interval: [quantile_sorted(&g, 0.025), quantile_sorted(&g, 0.975)],
                median: quantile_sorted(&g, 0.5),
                min: g[0],
                redraws: g.len() as u64,
                share_positive: share,
            },
        );
    }
    RobustnessRedrawn {
        contrasts,
        note: pairing_note(unaligned),
        pairing: "one draw index per cell, shared by the arms A, B, C and D of the cell (CRN pairing kept)".into(),
        redraws: cfg.redraws as u64,
        unaligned_cells: unaligned as u64,
    }
}

/// What the robustness block says about cells whose draws do not line up.
fn pairing_note(unaligned: usize) -> Option<String> {
    (unaligned > 0).then(|| {
        format!(
            "{unaligned} cell(s) whose arms carry different draw indices (e.g. a merge re-roll of one arm) \
             were redrawn per contrast, from the draw indices A, B and the other arm share there \
             (left out of a contrast where they share none)"
        )
    })
}
