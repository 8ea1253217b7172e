#!/usr/bin/env python3
"""NumPy / SciPy / statsmodels reference timing for `aegis analyze`.

What it measures: the wall time of the whole pre-registered analysis that
`aegis analyze` performs on a cell table and a step-score table, written as a
competent, vectorised numpy/scipy/statsmodels program (single-threaded BLAS,
like the Rust side). The clock starts after the imports and includes reading
both CSVs. Each of `--repeat` runs (default 3) redoes everything from reading
the files, with a fresh np.random.default_rng(seed); the reported
`seconds_total` and every entry of `seconds_by_part` are medians over the runs.

The analysis (timed part in brackets):

  [read_csv]     pandas.read_csv of cells.csv and scores.csv (pandas is used
                 for CSV reading only).
  [prepare]      dense arrays: success / steps / strong_steps by
                 (arm, cell = (task, seed), draw); per-signal episode index
                 (task, episode), labels, tasks.
  [arms]         per arm on the primary draw (draw 0): n, successes, marginal
                 rate, Wilson and Clopper-Pearson 95% intervals
                 (statsmodels proportion_confint), Newcombe interval of
                 arm - A (confint_proportions_2indep, method='newcomb'); on
                 the A-failing pool: recovered, RTR and its Wilson interval;
                 on A's successes: preserved / disrupted; duty cycle
                 sum(strong_steps) / sum(steps).
  [primary]      B>A (exact sign test on B's recoveries), B>C, B>D (exact
                 one-sided McNemar = scipy.stats.binomtest(b, b+c, .5,
                 'greater'), mid-P from scipy.stats.binom), Holm
                 (statsmodels multipletests); a paired bootstrap of the RTR
                 difference per contrast: `--boot` resamples of the pool's
                 cells, rng.integers(0, n, size=(chunk, n)) + fancy indexing
                 in chunks, 2.5/97.5% np.quantile (linear).
  [secondary]    B vs helm, B vs second_strong: same test and bootstrap;
                 the net benefit (over all cells where A and B ran, B-recovered
                 against B-disrupted cells, exact one-sided sign test and
                 mid-P); Benjamini-Hochberg over the three.
  [budget]       per arm: strong steps of the first draw summed over the
                 cells where the arm and B ran, on the A-failing pool and on
                 all cells, and their ratio to B's.
  [strata]       terciles of A's per-task success (descending, ties by task
                 name; round(n_tasks/3) easy and hard); in each stratum's pool
                 the three primary contrasts with p, mid-P and their own
                 `--boot` bootstrap (9 bootstraps).
  [robustness]   `--redraws` times: one draw index per (task, seed) picked
                 uniformly and shared by the arms A, B, C, D of the cell where
                 their draw sets are equal (per arm otherwise); A's pool
                 rebuilt from the picked A draws; RTR gaps
                 (b_wins - other_wins) / n_pairs of B>A, B>C, B>D; median,
                 2.5/97.5% quantiles, min, share > 0. Vectorised over redraws.
  [auroc_early]  per signal: episode score = mean of its step scores with
                 fraction <= 0.3 (+1e-9); AUROC (label 1 positive, ties 1/2,
                 scipy.stats.rankdata midranks); DeLong variance (Sun & Xu
                 midranks, ddof=1) and auc +/- 1.959963984540054*sqrt(var)
                 clipped to [0, 1]; task-cluster bootstrap (`--cluster-boot`
                 resamples of the tasks with replacement, episodes pooled
                 with multiplicity; one-class resamples skipped), 2.5/97.5%.
  [auroc_by_fraction]  per signal and read fraction f = 0.1 .. 1.0: AUROC of
                 the mean of steps with fraction <= f, and its task-cluster
                 bootstrap interval.

Task-cluster bootstrap: the default `--cluster-method counts` computes the
AUROC of each pooled resample exactly, without materialising it: with the
scores' distinct values (tie groups) g, per-task positive / negative counts
P[t, g], N[t, g] and the resample's task multiplicities w[b, t],
    AUROC_b = sum_g (wP)[b,g] * (cumsum_g (wN)[b,g] - (wN)[b,g] / 2)
              / (sum_g (wP)[b,g] * sum_g (wN)[b,g]),
two matrix products and a cumsum per chunk of resamples (one sort per
signal and fraction instead of one per resample). `--cluster-method pooled`
instead builds each resample's pooled episode vector and ranks it with
scipy.stats.rankdata, one resample at a time (the literal algorithm, slower).
Both give the same AUROC for the same multiplicities.

Random streams differ from the Rust tool's, so bootstrap intervals agree only
up to Monte-Carlo error; counts, p-values, point AUROCs and DeLong intervals
agree exactly (to rounding).

Run (DIR made by `cargo run --release --example make_analyze_example --
--seeds 70 --score-seeds 280 --draws 2 --out DIR`):

    python benches/analysis_reference.py --cells DIR/cells.csv --scores DIR/scores.csv

Defaults: --boot 10000 --cluster-boot 2000 --redraws 2000 --seed 0
--repeat 3. Prints ONE JSON object to stdout: seconds_total,
seconds_by_part, the per-run totals, library versions and a few results for a
sanity comparison with `aegis analyze`'s summary.json.
"""

import os

# Single-threaded BLAS (the Rust analysis is single-threaded), set before
# numpy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import scipy  # noqa: E402
import scipy.stats as st  # noqa: E402
import statsmodels  # noqa: E402
from statsmodels.stats.multitest import multipletests  # noqa: E402
from statsmodels.stats.proportion import (  # noqa: E402
    confint_proportions_2indep,
    proportion_confint,
)

Z_95 = 1.959963984540054
EDGE = 1e-9
EARLY_WINDOW = 0.30
READ_FRACTIONS = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
PRIMARY = ["A", "C", "D"]
SECONDARY = ["helm", "second_strong"]
# Elements of one chunk of a resampling index matrix (int64: 32 MiB).
CHUNK_ELEMS = 1 << 22


# --------------------------------------------------------------------------
# Small statistics helpers
# --------------------------------------------------------------------------

def sign_test(b, c):
    """One-sided exact McNemar / sign test: p = P(X >= b), mid-P; X~Bin(b+c, 1/2).

    n = 0 gives p = mid-P = 1 (no evidence either way)."""
    n = b + c
    if n == 0:
        return 1.0, 1.0
    p = st.binomtest(b, n, 0.5, alternative="greater").pvalue
    mid = st.binom.sf(b, n, 0.5) + 0.5 * st.binom.pmf(b, n, 0.5)
    return float(min(p, 1.0)), float(min(mid, 1.0))


def percentile_ci(values):
    lo, hi = np.quantile(values, [0.025, 0.975])
    return [float(lo), float(hi)]


def paired_bootstrap(delta, boot, rng):
    """Percentile CI of mean(delta) over `boot` resamples of the cells."""
    n = delta.size
    if n == 0:
        return None
    diffs = np.empty(boot)
    chunk = max(1, CHUNK_ELEMS // n)
    for start in range(0, boot, chunk):
        stop = min(boot, start + chunk)
        idx = rng.integers(0, n, size=(stop - start, n))
        diffs[start:stop] = delta[idx].mean(axis=1)
    return percentile_ci(diffs)


def auroc(labels, scores):
    """Mann-Whitney AUROC, labels True = positive, ties 1/2; None if one class."""
    m = int(labels.sum())
    n = labels.size - m
    if m == 0 or n == 0:
        return None
    ranks = st.rankdata(scores)
    return float((ranks[labels].sum() - m * (m + 1) / 2.0) / (m * n))


def delong(labels, scores):
    """AUROC, DeLong variance (Sun & Xu 2014 midranks) and clipped 95% CI."""
    pos = scores[labels]
    neg = scores[~labels]
    m, n = pos.size, neg.size
    if m == 0 or n == 0:
        return None
    combined = st.rankdata(np.concatenate([pos, neg]))
    within_pos = st.rankdata(pos)
    within_neg = st.rankdata(neg)
    auc = (combined[:m].sum() - m * (m + 1) / 2.0) / (m * n)
    v10 = (combined[:m] - within_pos) / n
    v01 = 1.0 - (combined[m:] - within_neg) / m
    var = (v10.var(ddof=1) if m > 1 else 0.0) / m + (v01.var(ddof=1) if n > 1 else 0.0) / n
    half = Z_95 * np.sqrt(var)
    return {
        "auroc": float(auc),
        "delong_ci": [float(max(auc - half, 0.0)), float(min(auc + half, 1.0))],
        "delong_variance": float(var),
        "n_failed": m,
        "n_episodes": m + n,
    }


def task_multiplicities(rng, n_resamples, n_clusters):
    """(n_resamples, n_clusters) counts of each cluster in each resample."""
    idx = rng.integers(0, n_clusters, size=(n_resamples, n_clusters))
    flat = idx + (np.arange(n_resamples) * n_clusters)[:, None]
    return np.bincount(flat.ravel(), minlength=n_resamples * n_clusters).reshape(
        n_resamples, n_clusters
    ).astype(np.float64)


def cluster_ci_counts(labels, scores, tasks, n_resamples, rng):
    """Task-cluster bootstrap CI of the AUROC via per-task tie-group counts."""
    present, t = np.unique(tasks, return_inverse=True)
    n_t = present.size
    uniq, g = np.unique(scores, return_inverse=True)
    n_g = uniq.size
    cell = t * n_g + g
    pos_counts = np.bincount(cell[labels], minlength=n_t * n_g).reshape(n_t, n_g).astype(np.float64)
    neg_counts = np.bincount(cell[~labels], minlength=n_t * n_g).reshape(n_t, n_g).astype(np.float64)
    w = task_multiplicities(rng, n_resamples, n_t)
    values = np.empty(n_resamples)
    chunk = max(1, CHUNK_ELEMS // (2 * n_g))
    for start in range(0, n_resamples, chunk):
        wc = w[start:start + chunk]
        gp = wc @ pos_counts
        gn = wc @ neg_counts
        below = np.cumsum(gn, axis=1)
        below -= 0.5 * gn
        num = np.einsum("ij,ij->i", gp, below)
        den = gp.sum(axis=1) * gn.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            values[start:start + chunk] = np.where(den > 0, num / den, np.nan)
    ok = ~np.isnan(values)
    skipped = int((~ok).sum())
    return (percentile_ci(values[ok]) if ok.any() else None), skipped


def cluster_ci_pooled(labels, scores, tasks, n_resamples, rng):
    """Same CI, pooling each resample's episodes and ranking them (literal)."""
    present = np.unique(tasks)
    order = np.argsort(tasks, kind="stable")
    bounds = np.searchsorted(tasks[order], present, side="left")
    ends = np.searchsorted(tasks[order], present, side="right")
    members = [order[a:b] for a, b in zip(bounds, ends)]
    draws = rng.integers(0, present.size, size=(n_resamples, present.size))
    values = []
    skipped = 0
    for row in draws:
        idx = np.concatenate([members[k] for k in row])
        a = auroc(labels[idx], scores[idx])
        if a is None:
            skipped += 1
        else:
            values.append(a)
    return (percentile_ci(np.asarray(values)) if values else None), skipped


# --------------------------------------------------------------------------
# The analysis
# --------------------------------------------------------------------------

class Timer:
    def __init__(self):
        self.parts = {}
        self._t = time.perf_counter()

    def lap(self, name):
        now = time.perf_counter()
        self.parts[name] = self.parts.get(name, 0.0) + (now - self._t)
        self._t = now


def codes(col):
    """(names, integer codes) of a categorical column as read by read_csv."""
    return col.cat.categories.to_numpy().astype(str), col.cat.codes.to_numpy().astype(np.int64)


def prepare_cells(df):
    task_names, task_idx = codes(df["task"])
    seeds, seed_idx = np.unique(df["seed"].to_numpy(), return_inverse=True)
    _, cell_idx = np.unique(task_idx * seeds.size + seed_idx, return_inverse=True)
    cell_task = np.empty(cell_idx.max() + 1, dtype=np.int64)
    cell_task[cell_idx] = task_idx
    arm_names, arm_idx = codes(df["arm"])
    draws, draw_idx = np.unique(df["draw"].to_numpy(), return_inverse=True)
    shape = (arm_names.size, cell_task.size, draws.size)
    succ = np.full(shape, -1, dtype=np.int8)
    succ[arm_idx, cell_idx, draw_idx] = df["success"].to_numpy(dtype=np.int8)
    steps = np.zeros(shape, dtype=np.int64)
    steps[arm_idx, cell_idx, draw_idx] = df["steps"].to_numpy(dtype=np.int64)
    strong = np.zeros(shape, dtype=np.int64)
    strong[arm_idx, cell_idx, draw_idx] = df["strong_steps"].to_numpy(dtype=np.int64)
    present = succ >= 0
    # The primary draw is the lowest draw present for each (arm, cell).
    first = present.argmax(axis=2)[..., None]
    take = lambda a: np.take_along_axis(a, first, axis=2)[..., 0]  # noqa: E731
    return {
        "task_names": task_names,
        "cell_task": cell_task,
        "arms": {name: i for i, name in enumerate(arm_names)},
        "succ_all": succ,
        "present_any": present.any(axis=2),
        "succ0": take(succ) == 1,
        "steps0": np.where(present.any(axis=2), take(steps), 0),
        "strong0": np.where(present.any(axis=2), take(strong), 0),
    }


def prepare_scores(df):
    out = {}
    signal_names, signal_col = codes(df["signal"])
    _, task_all = codes(df["task"])
    episode_all = df["episode"].to_numpy()
    for code in np.unique(signal_col):
        signal = signal_names[code]
        rows = signal_col == code
        task_idx = task_all[rows]
        episodes, ep_idx = np.unique(episode_all[rows], return_inverse=True)
        _, ep = np.unique(task_idx * episodes.size + ep_idx, return_inverse=True)
        n_ep = ep.max() + 1
        label_row = df["label"].to_numpy()[rows]
        lab_sum = np.bincount(ep, weights=label_row, minlength=n_ep)
        rows_per_ep = np.bincount(ep, minlength=n_ep)
        if np.any((lab_sum != 0) & (lab_sum != rows_per_ep)):
            raise SystemExit(f"signal {signal}: an episode has mixed labels")
        ep_task = np.empty(n_ep, dtype=np.int64)
        ep_task[ep] = task_idx
        out[str(signal)] = {
            "ep": ep,
            "n_ep": n_ep,
            "fraction": df["fraction"].to_numpy(dtype=np.float64)[rows],
            "score": df["score"].to_numpy(dtype=np.float64)[rows],
            "label": lab_sum > 0,
            "task": ep_task,
        }
    return out


def episode_scores(sig, f):
    """Mean score of each episode over steps with fraction <= f; drops empty episodes."""
    take = sig["fraction"] <= f + EDGE
    sums = np.bincount(sig["ep"], weights=np.where(take, sig["score"], 0.0), minlength=sig["n_ep"])
    counts = np.bincount(sig["ep"], weights=take, minlength=sig["n_ep"])
    ok = counts > 0
    return sig["label"][ok], sums[ok] / counts[ok], sig["task"][ok]


def contrast(c, pool, other, boot, rng):
    arms = c["arms"]
    b_i, o_i = arms["B"], arms[other]
    valid = pool & c["present_any"][b_i] & c["present_any"][o_i]
    sb = c["succ0"][b_i][valid]
    so = c["succ0"][o_i][valid]
    n = int(sb.size)
    b_wins = int(np.count_nonzero(sb & ~so))
    other_wins = 0 if other == "A" else int(np.count_nonzero(~sb & so))
    p, mid_p = sign_test(b_wins, other_wins)
    delta = sb.astype(np.int8) - so.astype(np.int8)
    return {
        "name": f"B>{other}",
        "b_wins": b_wins,
        "other_wins": other_wins,
        "n_pairs": n,
        "p": p,
        "mid_p": mid_p,
        "diff": (b_wins - other_wins) / n if n else None,
        "ci": paired_bootstrap(delta, boot, rng),
    }


def analyse(args, cluster_ci):
    timer = Timer()
    rng = np.random.default_rng(args.seed)

    # String columns are parsed straight into categoricals (codes + names).
    cells_df = pd.read_csv(args.cells, dtype={"task": "category", "arm": "category"})
    scores_df = pd.read_csv(args.scores, dtype={"task": "category", "signal": "category"})
    timer.lap("read_csv")

    c = prepare_cells(cells_df)
    sigs = prepare_scores(scores_df)
    timer.lap("prepare")

    arms = c["arms"]
    a = arms["A"]
    a_present = c["present_any"][a]
    a_succ = c["succ0"][a]
    pool = a_present & ~a_succ
    a_win = a_present & a_succ
    n_a_fail = int(pool.sum())

    # ---- per-arm table
    names = sorted(arms, key=arms.get)
    idx = np.array([arms[x] for x in names])
    pres = c["present_any"][idx]
    s0 = c["succ0"][idx] & pres
    n = pres.sum(axis=1)
    k = s0.sum(axis=1)
    wil = proportion_confint(k, n, alpha=0.05, method="wilson")
    cp = proportion_confint(k, n, alpha=0.05, method="beta")
    newc = confint_proportions_2indep(
        k, n, np.full_like(k, k[names.index("A")]), np.full_like(n, n[names.index("A")]),
        method="newcomb", compare="diff",
    )
    pool_n = (pres & pool).sum(axis=1)
    recovered = (s0 & pool).sum(axis=1)
    rtr_wil = proportion_confint(recovered, np.maximum(pool_n, 1), alpha=0.05, method="wilson")
    preserved = (s0 & a_win).sum(axis=1)
    disrupted = (pres & ~s0 & a_win).sum(axis=1)
    steps = c["steps0"][idx].sum(axis=1)
    strong = c["strong0"][idx].sum(axis=1)
    arms_out = {}
    for j, name in enumerate(names):
        arms_out[name] = {
            "n": int(n[j]),
            "success": int(k[j]),
            "marginal": float(k[j] / n[j]),
            "wilson": [float(wil[0][j]), float(wil[1][j])],
            "clopper_pearson": [float(cp[0][j]), float(cp[1][j])],
            "newcombe_vs_a": None if name == "A" else [float(newc[0][j]), float(newc[1][j])],
            "recovered": int(recovered[j]),
            "rtr": float(recovered[j] / pool_n[j]) if pool_n[j] else None,
            "rtr_wilson": [float(rtr_wil[0][j]), float(rtr_wil[1][j])] if pool_n[j] else None,
            "preserved": int(preserved[j]),
            "disrupted": int(disrupted[j]),
            "duty_cycle": float(strong[j] / steps[j]) if steps[j] else None,
        }
    timer.lap("arms")

    # ---- primary family
    primary = [contrast(c, pool, x, args.boot, rng) for x in PRIMARY]
    p_holm = multipletests([x["p"] for x in primary], method="holm")[1]
    for x, ph in zip(primary, p_holm):
        x["p_holm"] = float(ph)
    timer.lap("primary")

    # ---- secondary family
    secondary = [contrast(c, pool, x, args.boot, rng) for x in SECONDARY]
    b = arms["B"]
    both = a_present & c["present_any"][b]
    recovered_all = int(np.count_nonzero(both & ~a_succ & c["succ0"][b]))
    disrupted_all = int(np.count_nonzero(both & a_succ & ~c["succ0"][b]))
    nb_p, nb_mid = sign_test(recovered_all, disrupted_all)
    net_benefit = {"recovered": recovered_all, "disrupted": disrupted_all, "p": nb_p, "mid_p": nb_mid}
    p_bh = multipletests([x["p"] for x in secondary] + [nb_p], method="fdr_bh")[1]
    for x, pb in zip(secondary, p_bh):
        x["p_bh"] = float(pb)
    net_benefit["p_bh"] = float(p_bh[-1])
    timer.lap("secondary")

    # ---- budget parity: strong steps beside B's
    budget = {}
    for name in names:
        if name == "B":
            continue
        j = arms[name]
        with_b = c["present_any"][j] & c["present_any"][b]
        out_arm = {}
        for key, cells_in in (("a_fail", with_b & pool), ("all", with_b)):
            x_strong = int(c["strong0"][j][cells_in].sum())
            b_strong = int(c["strong0"][b][cells_in].sum())
            out_arm[key] = {"strong_steps": x_strong, "b_strong_steps": b_strong,
                            "ratio": x_strong / b_strong if b_strong else None}
        budget[name] = out_arm
    timer.lap("budget")

    # ---- strata: terciles of A's per-task success
    n_tasks = c["task_names"].size
    a_task_n = np.bincount(c["cell_task"][a_present], minlength=n_tasks)
    a_task_s = np.bincount(c["cell_task"][a_present & a_succ], minlength=n_tasks)
    rate = a_task_s / np.maximum(a_task_n, 1)
    order = np.lexsort((np.argsort(np.argsort(c["task_names"])), -rate))
    third = int(round(n_tasks / 3))
    stratum_of_task = np.full(n_tasks, 1)  # 0 easy, 1 medium, 2 hard
    stratum_of_task[order[:third]] = 0
    stratum_of_task[order[n_tasks - third:]] = 2
    cell_stratum = stratum_of_task[c["cell_task"]]
    strata = {}
    for s, sname in enumerate(["easy", "medium", "hard"]):
        spool = pool & (cell_stratum == s)
        strata[sname] = {
            "n_a_fail": int(spool.sum()),
            "primary": [contrast(c, spool, x, args.boot, rng) for x in PRIMARY],
        }
    timer.lap("strata")

    # ---- replicate robustness: vectorised over chunks of redraws
    succ_all = c["succ_all"]
    present = succ_all >= 0
    n_draws = present.sum(axis=2)
    # Compact each (arm, cell)'s present draws to the front, in draw order.
    packed = np.take_along_axis(succ_all, np.argsort(~present, axis=2, kind="stable"), axis=2)
    n_arms, n_cells, _ = succ_all.shape
    need = [arms["B"]] + [arms[x] for x in PRIMARY]
    # Cells whose arms A, B, C, D (those that ran there) carry the same draw
    # indices share one drawn index (the CRN pairing); others pick per arm.
    robust = [arms[x] for x in ("A", "B", "C", "D") if x in arms]
    pres_r = present[robust]
    has = pres_r.any(axis=2)
    union = (pres_r & has[:, :, None]).any(axis=0)
    aligned = np.all(~has[:, :, None] | (pres_r == union[None]), axis=(0, 2))
    n_union = union.sum(axis=1)
    gaps = {x: [] for x in PRIMARY}
    chunk = max(1, CHUNK_ELEMS // (n_arms * n_cells))
    arm_ax = np.arange(n_arms)[:, None]
    cell_ax = np.arange(n_cells)[None, :]
    for start in range(0, args.redraws, chunk):
        r = min(args.redraws, start + chunk) - start
        own = rng.integers(0, np.maximum(n_draws, 1), size=(r, n_arms, n_cells))
        shared = rng.integers(0, np.maximum(n_union, 1), size=(r, 1, n_cells))
        picks = np.where(aligned[None, None, :], shared, own)
        picked = packed[arm_ax, cell_ax, picks]  # (r, arms, cells), -1 where absent
        rpool = picked[:, a] == 0
        sb = picked[:, need[0]]
        for x, xi in zip(PRIMARY, need[1:]):
            sx = picked[:, xi]
            valid = rpool & (sb >= 0) & (sx >= 0)
            npairs = valid.sum(axis=1)
            bw = (valid & (sb == 1) & (sx == 0)).sum(axis=1)
            ow = (valid & (sb == 0) & (sx == 1)).sum(axis=1)
            keep = npairs > 0
            gaps[x].append((bw[keep] - ow[keep]) / npairs[keep])
    robustness = {}
    for x in PRIMARY:
        g = np.concatenate(gaps[x])
        q = np.quantile(g, [0.5, 0.025, 0.975])
        robustness[f"B>{x}"] = {
            "median": float(q[0]),
            "interval": [float(q[1]), float(q[2])],
            "min": float(g.min()),
            "share_positive": float((g > 0).mean()),
            "redraws": int(g.size),
        }
    timer.lap("robustness")

    # ---- early-window AUROC, DeLong, task-cluster bootstrap
    early = {}
    for signal, sig in sigs.items():
        labels, scores, tasks = episode_scores(sig, EARLY_WINDOW)
        d = delong(labels, scores)
        if d is not None:
            d["cluster_ci"], d["cluster_resamples_skipped"] = cluster_ci(
                labels, scores, tasks, args.cluster_boot, rng
            )
        early[signal] = d
    timer.lap("auroc_early")

    # ---- AUROC by read fraction
    by_fraction = {}
    for signal, sig in sigs.items():
        curve = []
        for f in READ_FRACTIONS:
            labels, scores, tasks = episode_scores(sig, f)
            auc = auroc(labels, scores)
            ci = cluster_ci(labels, scores, tasks, args.cluster_boot, rng)[0] if auc is not None else None
            curve.append({"fraction": f, "auroc": auc, "cluster_ci": ci})
        by_fraction[signal] = curve
    timer.lap("auroc_by_fraction")

    results = {
        "n_cells": int(n_cells),
        "n_a_fail": n_a_fail,
        "arms": arms_out,
        "primary": primary,
        "secondary": secondary,
        "net_benefit": net_benefit,
        "budget": budget,
        "strata": strata,
        "robustness": robustness,
        "auroc_early": early,
        "auroc_by_fraction": by_fraction,
    }
    return timer.parts, results


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", required=True)
    ap.add_argument("--scores", required=True)
    ap.add_argument("--boot", type=int, default=10_000)
    ap.add_argument("--cluster-boot", type=int, default=2_000)
    ap.add_argument("--redraws", type=int, default=2_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cluster-method", choices=["counts", "pooled"], default="counts")
    ap.add_argument("--full", action="store_true", help="print every result, not just the sanity subset")
    args = ap.parse_args()
    cluster_ci = cluster_ci_counts if args.cluster_method == "counts" else cluster_ci_pooled

    totals, parts_runs, results = [], [], None
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        parts, results = analyse(args, cluster_ci)
        totals.append(time.perf_counter() - t0)
        parts_runs.append(parts)

    def slim(x):
        return {k: x[k] for k in ("name", "b_wins", "other_wins", "n_pairs", "p", "p_holm", "p_bh",
                                   "mid_p", "diff", "ci") if k in x}

    out = {
        "seconds_total": statistics.median(totals),
        "seconds_by_part": {k: statistics.median(p[k] for p in parts_runs) for k in parts_runs[0]},
        "seconds_total_runs": totals,
        "repeat": len(totals),
        "settings": {"boot": args.boot, "cluster_boot": args.cluster_boot, "redraws": args.redraws,
                     "seed": args.seed, "cluster_method": args.cluster_method, "blas_threads": 1},
        "n_cells": results["n_cells"],
        "n_a_fail": results["n_a_fail"],
        "primary": [slim(x) for x in results["primary"]],
        "secondary": [slim(x) for x in results["secondary"]],
        "net_benefit": results["net_benefit"],
        "budget": results["budget"],
        "robustness": results["robustness"],
        "auroc_early": results["auroc_early"],
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "statsmodels": statsmodels.__version__,
        "pandas": pd.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    if args.full:
        out["results"] = results
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
