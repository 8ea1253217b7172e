"""fit_probe: the runner's recipe on a user's own features."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import aegis_reflex as ar


def synthetic(n_episodes: int = 60, d: int = 6, seed: int = 0):
    """Failing episodes' early features are shifted along a fixed direction."""
    rng = np.random.default_rng(seed)
    direction = rng.standard_normal(d)
    rows, labels, episodes, fractions = [], [], [], []
    for e in range(n_episodes):
        failed = e % 2
        for b in range(10):
            rows.append(rng.standard_normal(d) + 1.5 * failed * direction)
            labels.append(failed)
            episodes.append(f"ep{e}")
            fractions.append(b / 10)
    return np.asarray(rows, np.float32), np.asarray(labels), episodes, np.asarray(fractions)


def test_a_separable_probe_has_a_high_test_auroc_with_its_delong_interval(tmp_path: Path) -> None:
    x, y, ep, f = synthetic()
    probe = ar.fit_probe(
        x,
        y,
        ep,
        f,
        kind="mlp",
        hidden=16,
        epochs=200,
        patience=30,
        tap="expert.layers.15.self_attn.o_proj",
        chunk=10,
        horizon=280,
    )
    report = probe.report
    assert report["split"]["train"] + report["split"]["validation"] + report["split"]["test"] == 60
    lo, hi = report["test"]["delong_ci"]
    assert report["test"]["early_auroc"] > 0.9 and lo <= report["test"]["early_auroc"] <= hi
    assert probe.extra["chunk"] == 10 and probe.extra["horizon"] == 280
    assert probe.tap == "expert.layers.15.self_attn.o_proj" and probe.kind == "mlp"
    probe.save(tmp_path / "probe.safetensors")
    back = ar.Probe.load(tmp_path / "probe.safetensors")
    assert np.array_equal(back.score_batch(x), probe.score_batch(x))


def test_the_fit_is_deterministic_and_reads_only_the_early_window() -> None:
    x, y, ep, f = synthetic(seed=1)
    a = ar.fit_probe(x, y, ep, f, kind="linear", epochs=50, patience=10, seed=3)
    b = ar.fit_probe(x, y, ep, f, kind="linear", epochs=50, patience=10, seed=3)
    assert np.array_equal(a.score_batch(x), b.score_batch(x))
    # Rows after the early window do not change the fit.
    late = f > 0.3
    x2 = x.copy()
    x2[late] = 100.0
    c = ar.fit_probe(x2, y, ep, f, kind="linear", epochs=50, patience=10, seed=3)
    assert np.array_equal(a.score_batch(x), c.score_batch(x))
