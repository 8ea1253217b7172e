"""The gate driven from Python: captures in, decisions out, as replay decides."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import FIXTURES

import aegis_reflex as ar


@pytest.fixture(scope="module")
def gate() -> ar.Gate:
    probe = ar.Probe.load(FIXTURES / "probe.safetensors")
    thresholds = ar.Thresholds.load(FIXTURES / "thresholds.json")
    return ar.Gate(probe, thresholds, horizon=280)


def captures(rng: np.random.Generator, c: int, d: int) -> list[np.ndarray]:
    """Ten flow-step captures of [12 positions × d] whose mean drifts with the chunk."""
    return [(rng.standard_normal((12, d)) + 0.08 * c).astype(np.float32) for _ in range(10)]


def test_a_gate_fed_captures_decides_as_replay_on_its_scores(gate: ar.Gate) -> None:
    rng = np.random.default_rng(7)
    ep = gate.episode()
    decisions = []
    while not ep.is_over:
        t = ep.next_step
        for x in captures(rng, t // 10, ep.d):
            ep.push_capture(x)
        decisions.append(ep.decide(t))
    assert len(decisions) == 28
    steps = [d.step for d in decisions]
    scores = [d.score for d in decisions]
    replayed = ar.replay(ar.Thresholds.load(FIXTURES / "thresholds.json"), steps, scores, 280)
    assert replayed == decisions
    summary = ep.summary()
    assert summary["chunks"] == 28
    assert summary["fires"] == sum(d.event == "fire" for d in decisions)


def test_the_score_is_the_probe_of_the_pooled_captures(gate: ar.Gate) -> None:
    probe = ar.Probe.load(FIXTURES / "probe.safetensors")
    rng = np.random.default_rng(3)
    xs = captures(rng, 5, probe.d)
    ep = gate.episode()
    for x in xs:
        ep.push_capture(x)
    pooled = np.mean([x[:10] for x in xs], axis=(0, 1), dtype=np.float64).astype(np.float32)
    expected = probe.score_batch(pooled[None, :])[0]
    assert ep.decide(0).score == pytest.approx(float(expected), abs=1e-6)


def test_captures_in_other_layouts_give_the_same_decisions(gate: ar.Gate) -> None:
    rng = np.random.default_rng(11)
    xs = captures(rng, 3, 8)
    plain, batched, fortran, sliced = (gate.episode() for _ in range(4))
    for x in xs:
        plain.push_capture(x)
        batched.push_capture(x[None])  # [1 × positions × d]
        fortran.push_capture(np.asfortranarray(x))  # not C-contiguous: copied
        wide = np.zeros((12, 16), dtype=np.float32)
        wide[:, 3:11] = x
        sliced.push_capture(wide[:, 3:11])  # a strided view
    first = plain.decide(0)
    for e in (batched, fortran, sliced):
        assert e.decide(0) == first


def test_decide_score_takes_an_external_score(gate: ar.Gate) -> None:
    ep = gate.episode()
    d = ep.decide_score(0, 0.25)
    assert (d.step, d.score, d.mode, d.event) == (0, 0.25, "weak", None)
    assert ep.next_step == 10
    fault = ep.decide_score(10, math.nan)
    assert fault.fault and fault.mode == "weak"  # before t_min a fault cannot fire


def test_a_stratum_episode_uses_its_table(gate: ar.Gate) -> None:
    thresholds = ar.Thresholds.load(FIXTURES / "thresholds.json")
    stratum = thresholds.strata[0]
    ep = gate.episode(stratum)
    assert ep.decide_score(0, 0.1).upper == thresholds.table(stratum)[0][0]


def test_pool_gives_the_feature_the_gate_scores(gate: ar.Gate) -> None:
    probe = ar.Probe.load(FIXTURES / "probe.safetensors")
    xs = captures(np.random.default_rng(5), 2, probe.d)
    ep = gate.episode()
    for x in xs:
        ep.push_capture(x)
    feature = ar.pool(xs, chunk=10)
    assert feature.shape == (probe.d,)
    assert ep.decide(0).score == pytest.approx(
        float(probe.score_batch(feature[None, :])[0]), abs=1e-6
    )
    last = ar.pool(xs, chunk=10, select="last", positions="all")
    np.testing.assert_allclose(last, xs[-1].mean(axis=0), rtol=1e-5)
    with pytest.raises(ar.AegisError, match="captures is"):
        ar.pool(xs, select="first")


def test_reprs_read_as_python(gate: ar.Gate) -> None:
    d = gate.episode().decide_score(0, 0.5)
    assert repr(d).startswith("Decision(step=0, score=0.5,") and "mode='weak', event=None" in repr(
        d
    )
    assert repr(ar.Probe.load(FIXTURES / "probe.safetensors")).startswith("Probe(kind='mlp', d=8")


def test_help_shows_the_real_defaults_and_the_repr_says_what_a_gate_is(gate: ar.Gate) -> None:
    import inspect

    params = inspect.signature(ar.Gate).parameters
    assert params["cost_weak"].default == 0.45
    assert params["cost_probe"].default == 0.0
    assert params["cost_strong"].default == 4.14
    assert "Ellipsis" not in str(inspect.signature(ar.Gate))
    # The written-out defaults are the gate's own: a gate given them explicitly
    # accounts the same compute as one given none.
    probe = ar.Probe.load(FIXTURES / "probe.safetensors")
    thresholds = ar.Thresholds.load(FIXTURES / "thresholds.json")
    explicit = ar.Gate(
        probe, thresholds, horizon=280, cost_weak=0.45, cost_probe=0.0, cost_strong=4.14
    )
    a, b = gate.episode(), explicit.episode()
    for t in range(0, 100, 10):
        a.decide_score(t, 0.99)
        b.decide_score(t, 0.99)
    assert a.summary() == b.summary()
    assert repr(gate).startswith("Gate(horizon=280, chunk=10, hold=3, t_min=")
    ep = gate.episode()
    assert repr(ep) == f"Episode(d={ep.d}, next_step=0, mode='weak', captures=0, is_over=False)"


def test_the_error_is_named_where_users_import_it_and_negative_counts_are_refused(
    gate: ar.Gate,
) -> None:
    assert ar.AegisError.__module__ == "aegis_reflex"
    assert ar.AegisError.__qualname__ == "AegisError"
    ep = gate.episode()
    with pytest.raises(ar.AegisError, match=r"step = -1: must be a whole number >= 0"):
        ep.decide(-1)
    with pytest.raises(ar.AegisError, match=r"step = -10"):
        ep.decide_score(-10, 0.5)
    probe = ar.Probe.load(FIXTURES / "probe.safetensors")
    thresholds = ar.Thresholds.load(FIXTURES / "thresholds.json")
    with pytest.raises(ar.AegisError, match=r"horizon = -5"):
        ar.Gate(probe, thresholds, horizon=-5)
    with pytest.raises(ar.AegisError, match=r"horizon = -1"):
        ar.replay(thresholds, [0], [0.1], -1)


def test_probe_load_names_the_path_it_was_given(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match=r"nope/probe\.safetensors: no such file"):
        ar.Probe.load("nope/probe.safetensors")
    with pytest.raises(ar.AegisError, match=r"is a directory; give the probe's \.safetensors"):
        ar.Probe.load(tmp_path)


def test_a_report_beside_the_probe_is_its_report(tmp_path) -> None:
    import json
    import shutil

    for name in ("probe.safetensors", "probe.json"):
        shutil.copy(FIXTURES / name, tmp_path / name)
    probe = ar.Probe.load(tmp_path / "probe.safetensors")
    assert probe.report is None  # nothing beside it
    report = {"kind": probe.kind, "d": probe.d, "test": {"early_auroc": 0.8}}
    (tmp_path / "report.json").write_text(json.dumps(report))
    assert ar.Probe.load(tmp_path / "probe.safetensors").report == report
    # A report of another probe is not taken for this one's.
    (tmp_path / "report.json").write_text(json.dumps({**report, "d": probe.d + 1}))
    assert ar.Probe.load(tmp_path / "probe.safetensors").report is None


def test_a_stratum_that_fell_back_to_the_shared_table_can_be_deployed(tmp_path) -> None:
    import json

    doc = json.loads((FIXTURES / "thresholds.json").read_text())
    doc.setdefault("stratum_source", {})["hard"] = "shared (no calibration scores in this stratum)"
    doc["tables"].pop("hard", None)
    path = tmp_path / "thresholds.json"
    path.write_text(json.dumps(doc))
    thresholds = ar.Thresholds.load(path)
    assert "hard" in thresholds.strata
    assert thresholds.table("hard") == thresholds.table()
    gate = ar.Gate(ar.Probe.load(FIXTURES / "probe.safetensors"), thresholds, horizon=280)
    hard, shared = gate.episode("hard"), gate.episode()
    for t in range(0, 100, 10):
        assert hard.decide_score(t, 0.6) == shared.decide_score(t, 0.6)
    with pytest.raises(ar.AegisError, match=r'no threshold table for stratum "hrad"'):
        gate.episode("hrad")
