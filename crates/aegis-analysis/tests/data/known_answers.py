#!/usr/bin/env python3
"""Known-answer test vectors for the aegis-analysis statistics crate.

Deterministic and self-contained: `python known_answers.py` writes
known_answers.json next to this file. Requires scipy, statsmodels, numpy,
scikit-learn, confidenceinterval and MLstatkit (the last two only as DeLong
cross-checks; see the "auroc" notes below).

All floats are stored at full float64 precision (json.dump of Python floats).
"""
import json
import math
import os
import platform
from importlib.metadata import version

import numpy as np
import scipy
import scipy.stats as st
import sklearn
import sklearn.metrics
import statsmodels
from statsmodels.stats.contingency_tables import mcnemar
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.proportion import (confint_proportions_2indep,
                                          proportion_confint)

import confidenceinterval
from confidenceinterval import roc_auc_score as ci_roc_auc_score
from MLstatkit import Delong_test

Z975 = 1.959963984540054  # norm.ppf(0.975)
assert abs(st.norm.ppf(0.975) - Z975) < 1e-15


def f(x):
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"non-finite value {x}")
    return x


# ---------------------------------------------------------------- binomial
def binom_greater(k, n):
    p = st.binomtest(k, n, 0.5, alternative="greater").pvalue
    # Convention check: scipy 'greater' p-value is P(X >= k) = sf(k-1).
    assert abs(p - st.binom.sf(k - 1, n, 0.5)) < 1e-14 * max(1.0, p), (k, n)
    mid = st.binom.sf(k, n, 0.5) + 0.5 * st.binom.pmf(k, n, 0.5)
    return f(p), f(mid)


def section_binomial():
    cases = [(0, 1), (1, 1), (5, 10), (7, 10), (10, 10), (0, 10), (15, 20),
             (30, 45), (130, 250), (260, 400), (1, 2), (3, 3), (200, 300),
             (501, 1000)]
    out = []
    for k, n in cases:
        p, mid = binom_greater(k, n)
        out.append({"k": k, "n": n, "p_value": p, "mid_p": mid})
    return out


def section_mcnemar():
    cases = [(10, 3), (3, 10), (0, 0), (25, 25), (40, 12), (1, 0), (0, 1),
             (60, 35)]
    out = []
    for b, c in cases:
        n = b + c
        if n == 0:
            # Convention: no discordant pairs -> no evidence; p = mid_p = 1.
            out.append({"b": b, "c": c, "p_value": 1.0, "mid_p": 1.0,
                        "two_sided_statsmodels": None,
                        "note": "n=b+c=0: convention p_value=mid_p=1.0 "
                                "(not computed by scipy); statsmodels not called"})
            continue
        p, mid = binom_greater(b, n)
        ts = mcnemar([[0, b], [c, 0]], exact=True).pvalue
        out.append({"b": b, "c": c, "p_value": p, "mid_p": mid,
                    "two_sided_statsmodels": f(ts)})
    return out


# --------------------------------------------------------------- multitest
MT_CASES = [[0.01, 0.04, 0.03], [0.2, 0.01, 0.5],
            [0.001, 0.0125, 0.049, 0.05, 0.9], [0.04, 0.04, 0.04], [0.5],
            [0.03, 0.02, 0.01, 0.04]]


def section_multitest(method):
    return [{"p": list(p),
             "adjusted": [f(x) for x in multipletests(p, method=method)[1]]}
            for p in MT_CASES]


# ------------------------------------------------------------- proportions
PROP_CASES = [(0, 10), (10, 10), (3, 10), (1, 1), (0, 1), (50, 100),
              (93, 700), (266, 700), (7, 13), (1, 250)]


def wilson_closed_form(k, n, z=Z975):
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return centre - half, centre + half


def section_prop(method):
    out = []
    for k, n in PROP_CASES:
        lo, hi = proportion_confint(k, n, alpha=0.05, method=method)
        if method == "wilson":
            clo, chi = wilson_closed_form(k, n)
            assert abs(clo - lo) < 1e-12 and abs(chi - hi) < 1e-12, (k, n)
        else:  # Clopper-Pearson cross-check against beta quantiles
            clo = 0.0 if k == 0 else st.beta.ppf(0.025, k, n - k + 1)
            chi = 1.0 if k == n else st.beta.ppf(0.975, k + 1, n - k)
            assert abs(clo - lo) < 1e-12 and abs(chi - hi) < 1e-12, (k, n)
        out.append({"k": k, "n": n, "lo": f(lo), "hi": f(hi)})
    return out


def newcombe_closed_form(k1, n1, k2, n2):
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson_closed_form(k1, n1)
    l2, u2 = wilson_closed_form(k2, n2)
    d = p1 - p2
    lo = d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2)
    hi = d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)
    return lo, hi


def section_newcombe():
    cases = [(56, 70, 48, 80), (9, 10, 3, 10), (0, 10, 0, 10),
             (10, 10, 0, 10), (266, 700, 93, 700), (5, 56, 0, 29)]
    out = []
    for k1, n1, k2, n2 in cases:
        lo, hi = confint_proportions_2indep(k1, n1, k2, n2, method="newcomb",
                                            compare="diff", alpha=0.05)
        clo, chi = newcombe_closed_form(k1, n1, k2, n2)
        assert abs(clo - lo) < 1e-12 and abs(chi - hi) < 1e-12, (k1, n1, k2, n2)
        out.append({"k1": k1, "n1": n1, "k2": k2, "n2": n2,
                    "lo": f(lo), "hi": f(hi)})
    return out


# ------------------------------------------------------------------- AUROC
def midrank(x):
    """1-based midranks, float64 (ties get the average rank)."""
    x = np.asarray(x, dtype=np.float64)
    order = np.argsort(x, kind="mergesort")
    z = x[order]
    n = len(x)
    t = np.zeros(n, dtype=np.float64)
    i = 0
    while i < n:
        j = i
        while j < n and z[j] == z[i]:
            j += 1
        t[i:j] = 0.5 * (i + j - 1) + 1.0
        i = j
    out = np.empty(n, dtype=np.float64)
    out[order] = t
    return out


def delong_self(labels, scores):
    """DeLong (1988) variance via Sun & Xu (2014) midranks, float64.

    var = S10/m + S01/n, with S10, S01 the sample variances (ddof=1) of the
    structural components V10_i (positives) and V01_j (negatives).
    """
    labels = np.asarray(labels)
    scores = np.asarray(scores, dtype=np.float64)
    pos = scores[labels == 1]
    neg = scores[labels == 0]
    m, n = len(pos), len(neg)
    tz = midrank(np.concatenate([pos, neg]))
    tx = midrank(pos)
    ty = midrank(neg)
    auc = (tz[:m].sum() - m * (m + 1) / 2.0) / (m * n)
    v10 = (tz[:m] - tx) / n          # per-positive component
    v01 = 1.0 - (tz[m:] - ty) / m    # per-negative component
    var = np.var(v10, ddof=1) / m + np.var(v01, ddof=1) / n
    return float(auc), float(var)


def auroc_inputs():
    cases = {}
    cases["a_small"] = ([0, 0, 1, 1], [0.1, 0.4, 0.35, 0.8])
    cases["b_ties"] = ([0, 0, 0, 1, 1, 1, 0, 1],
                       [0.2, 0.5, 0.5, 0.5, 0.9, 0.3, 0.1, 0.5])
    cases["c_separated"] = ([0, 0, 1, 1, 1], [1.0, 2.0, 3.0, 4.0, 5.0])
    rng = np.random.default_rng(7)
    lab = (rng.random(60) < 0.4).astype(int)
    sc = np.round(lab * 0.8 + rng.normal(size=60), 2)
    cases["d_rng7_n60"] = ([int(v) for v in lab], [float(v) for v in sc])
    rng = np.random.default_rng(11)
    lab = (rng.random(300) < 0.4).astype(int)
    sc = np.round(lab * 0.5 + rng.normal(size=300), 3)
    cases["e_rng11_n300"] = ([int(v) for v in lab], [float(v) for v in sc])
    return cases


DELONG_DIFFS = {"confidenceinterval_var": 0.0, "confidenceinterval_auc": 0.0,
                "mlstatkit_ci": 0.0}


def section_auroc():
    out = []
    for name, (labels, scores) in auroc_inputs().items():
        y = np.array(labels, dtype=int)
        s = np.array(scores, dtype=np.float64)
        auc_sk = float(sklearn.metrics.roc_auc_score(y, s))
        auc, var = delong_self(y, s)
        assert abs(auc - auc_sk) < 1e-12, name
        half = Z975 * math.sqrt(max(var, 0.0))
        lo, hi = max(0.0, auc_sk - half), min(1.0, auc_sk + half)

        # Package 1: confidenceinterval (plain normal CI, NOT clipped;
        # internally float32 midranks/components).
        p_auc, (p_lo, p_hi) = ci_roc_auc_score(list(y), list(s),
                                              confidence_level=0.95,
                                              method="delong")
        from confidenceinterval.delong import delong_roc_variance
        _, p_var_direct = delong_roc_variance(y, s)
        p_var_direct = float(np.asarray(p_var_direct))
        DELONG_DIFFS["confidenceinterval_var"] = max(
            DELONG_DIFFS["confidenceinterval_var"], abs(p_var_direct - var))
        DELONG_DIFFS["confidenceinterval_auc"] = max(
            DELONG_DIFFS["confidenceinterval_auc"], abs(float(p_auc) - auc_sk))

        # Package 2: MLstatkit (float64 midranks, normal CI clipped to [0,1]).
        # It only exposes per-model CIs from a two-model test; model B = -s.
        _, _, m_ci_a, _, m_auc_a, _, _ = Delong_test(
            y, s, -s, alpha=0.95, n_boot=200, random_state=0)
        DELONG_DIFFS["mlstatkit_ci"] = max(
            DELONG_DIFFS["mlstatkit_ci"], abs(m_ci_a[0] - lo), abs(m_ci_a[1] - hi))

        out.append({
            "name": name,
            "labels": [int(v) for v in y],
            "scores": [float(v) for v in s],
            "auroc": f(auc_sk),
            "delong_var": f(var),
            "delong_lo": f(lo),
            "delong_hi": f(hi),
            "package_var": f(p_var_direct),
            "package_auc": f(p_auc),
            "package_ci": [f(p_lo), f(p_hi)],
            "mlstatkit_ci": [f(m_ci_a[0]), f(m_ci_a[1])],
        })
    return out


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    data = {
        "generator": {
            "python": platform.python_version(),
            "scipy": scipy.__version__,
            "statsmodels": statsmodels.__version__,
            "numpy": np.__version__,
            "sklearn": sklearn.__version__,
            "delong_package": "self-implemented (float64 Sun & Xu 2014 "
                              "midrank DeLong, ddof=1), cross-checked against "
                              f"confidenceinterval {version('confidenceinterval')} "
                              f"and MLstatkit {version('MLstatkit')}",
            "script": "known_answers.py",
        },
        "notes": {
            "binomial_greater": "p_value = scipy binomtest(k,n,0.5,'greater') "
                                "= P(X >= k); mid_p = P(X > k) + 0.5*P(X = k).",
            "mcnemar_greater": "k=b, n=b+c, same definitions as binomial_greater; "
                               "n=0 emits p_value=mid_p=1.0 by convention. "
                               "two_sided_statsmodels = statsmodels mcnemar exact "
                               "= min(1, 2*P(X <= min(b,c))).",
            "holm": "statsmodels multipletests(method='holm')[1]",
            "bh": "statsmodels multipletests(method='fdr_bh')[1]",
            "wilson": "statsmodels proportion_confint(alpha=0.05, method='wilson'); "
                      "checked vs closed form with z=1.959963984540054",
            "clopper_pearson": "statsmodels proportion_confint(alpha=0.05, "
                               "method='beta'); lo=0 at k=0, hi=1 at k=n",
            "newcombe_diff": "statsmodels confint_proportions_2indep(method="
                             "'newcomb', compare='diff', alpha=0.05) for p1-p2; "
                             "checked vs Newcombe (1998) method 10 closed form",
            "auroc": "auroc = sklearn roc_auc_score (ties 1/2). delong_var = "
                     "self-implemented float64 DeLong (Sun & Xu midranks, "
                     "sample variances with ddof=1: var = S10/m + S01/n). "
                     "delong_lo/hi = auroc -/+ 1.959963984540054*sqrt(var) "
                     "clipped to [0,1]. package_var/package_auc/package_ci = "
                     "confidenceinterval roc_auc_score(method='delong') "
                     "(unclipped normal CI; float32 internals, so agrees only "
                     "to ~1e-8). mlstatkit_ci = MLstatkit Delong_test per-model "
                     "CI (float64, clipped normal) for the same scores.",
        },
        "binomial_greater": section_binomial(),
        "mcnemar_greater": section_mcnemar(),
        "holm": section_multitest("holm"),
        "bh": section_multitest("fdr_bh"),
        "wilson": section_prop("wilson"),
        "clopper_pearson": section_prop("beta"),
        "newcombe_diff": section_newcombe(),
        "auroc": section_auroc(),
    }
    data["generator"]["delong_max_abs_diff"] = {k: float(v)
                                                for k, v in DELONG_DIFFS.items()}
    path = os.path.join(here, "known_answers.json")
    with open(path, "w") as fh:
        json.dump(data, fh, indent=1, allow_nan=False)
        fh.write("\n")
    print("wrote", path)
    print("delong max abs diffs:", data["generator"]["delong_max_abs_diff"])


if __name__ == "__main__":
    main()
