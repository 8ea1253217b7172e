"""Bad input raises the right exception with a message that names the problem."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import EXAMPLES, FIXTURES

import aegis_reflex as ar


@pytest.fixture
def episode() -> ar.Episode:
    probe = ar.Probe.load(FIXTURES / "probe.safetensors")
    gate = ar.Gate(probe, ar.Thresholds.load(FIXTURES / "thresholds.json"), horizon=280)
    return gate.episode()


def test_the_package_error_is_a_value_error() -> None:
    assert issubclass(ar.AegisError, ValueError)


def test_a_capture_of_the_wrong_dtype_is_a_type_error(episode: ar.Episode) -> None:
    with pytest.raises(TypeError, match="float32, got float64"):
        episode.push_capture(np.zeros((10, 8)))
    with pytest.raises(TypeError, match="float32, got int64"):
        episode.push_capture(np.zeros((10, 8), dtype=np.int64))


def test_a_capture_of_the_wrong_shape_names_both_widths(episode: ar.Episode) -> None:
    with pytest.raises(ar.AegisError, match="expected 8, got 7"):
        episode.push_capture(np.zeros((10, 7), dtype=np.float32))
    with pytest.raises(ValueError, match=r"\[positions × d\]"):
        episode.push_capture(np.zeros((2, 10, 8), dtype=np.float32))
    with pytest.raises(ar.AegisError, match="fewer than the executed H"):
        episode.push_capture(np.zeros((4, 8), dtype=np.float32))


def test_a_nan_capture_is_a_logged_fault_not_a_crash(episode: ar.Episode) -> None:
    x = np.zeros((10, 8), dtype=np.float32)
    x[3, 2] = np.nan
    episode.push_capture(x)
    d = episode.decide(0)
    assert d.fault and math.isnan(d.score)
    assert episode.summary()["fault_steps"] == [0]


def test_decisions_out_of_order_or_without_captures(episode: ar.Episode) -> None:
    with pytest.raises(ar.AegisError, match="no activation was captured"):
        episode.decide(0)
    episode.push_capture(np.zeros((10, 8), dtype=np.float32))
    with pytest.raises(ar.AegisError, match="expected the next chunk boundary, step 0"):
        episode.decide(20)


def test_a_gate_that_does_not_fit_its_probe_is_refused() -> None:
    probe = ar.Probe.load(FIXTURES / "probe.safetensors")  # trained with H = 10, T = 280
    thresholds = ar.Thresholds.load(FIXTURES / "thresholds.json")
    with pytest.raises(ar.AegisError, match="chunk = 10.*configured with 5"):
        ar.Gate(probe, thresholds, horizon=280, chunk=5)
    with pytest.raises(ar.AegisError, match="horizon = 280.*configured with 300"):
        ar.Gate(probe, thresholds, horizon=300)
    with pytest.raises(ar.AegisError, match="hold"):
        ar.Gate(probe, thresholds, horizon=280, hold=0)
    with pytest.raises(ar.AegisError, match="fault_policy"):
        ar.Gate(probe, thresholds, horizon=280, fault_policy="ignore")
    with pytest.raises(ar.AegisError, match='stratum "nope"'):
        ar.Gate(probe, thresholds, horizon=280).episode("nope")


def test_missing_files_are_file_not_found(tmp_path: Path) -> None:
    # The missing file the user named, not a sidecar derived from it.
    with pytest.raises(FileNotFoundError, match="nope.safetensors"):
        ar.Probe.load(tmp_path / "nope.safetensors")
    with pytest.raises(FileNotFoundError, match="nope.json"):
        ar.Thresholds.load(tmp_path / "nope.json")
    with pytest.raises(FileNotFoundError):
        ar.calibrate(tmp_path / "nope.csv")
    with pytest.raises(FileNotFoundError, match="nope.toml"):
        ar.audit(tmp_path / "nope.toml")


def test_a_corrupt_threshold_file_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "t.json"
    bad.write_text('{"alpha": 0.1, "bins": 10')
    with pytest.raises(ar.AegisError, match="t.json: not JSON"):
        ar.Thresholds.load(bad)


def test_a_missing_column_is_named() -> None:
    frame = pd.read_csv(EXAMPLES / "replay" / "calibration.csv").drop(columns="fraction")
    with pytest.raises(ar.AegisError, match='missing column "fraction"'):
        ar.calibrate(frame)
    cells = pd.read_csv(EXAMPLES / "analyze" / "cells.csv").drop(columns="success")
    with pytest.raises(ar.AegisError, match='<cells>: line 1: missing column "success"'):
        ar.analyze(cells, boot=10)


def test_bad_values_are_named_with_their_row() -> None:
    frame = pd.read_csv(EXAMPLES / "replay" / "calibration.csv")
    frame.loc[5, "score"] = np.inf
    with pytest.raises(ar.AegisError, match="line 7.*must be finite"):
        ar.calibrate(frame)
    with pytest.raises(ar.AegisError, match="alpha"):
        ar.calibrate(EXAMPLES / "replay" / "calibration.csv", alpha=1.5)
    with pytest.raises(ValueError, match="differ in length"):
        ar.calibrate({"episode": ["a", "b"], "fraction": [0.1], "score": [0.2, 0.3]})
    with pytest.raises(TypeError, match="DataFrame"):
        ar.calibrate(42)  # type: ignore[arg-type]


def test_replay_checks_its_arrays() -> None:
    t = ar.Thresholds.load(EXAMPLES / "replay" / "thresholds.json")
    with pytest.raises(ar.AegisError, match="steps has 2 entries and scores 3"):
        ar.replay(t, [0, 10], [0.1, 0.2, 0.3], 280)
    with pytest.raises(ar.AegisError, match=r"steps\[1\] = 20.*step 10"):
        ar.replay(t, [0, 20], [0.1, 0.2], 280)
    with pytest.raises(TypeError, match="integers"):
        ar.replay(t, [0, 10.5], [0.1, 0.2], 280)
    with pytest.raises(ValueError, match="float32 range"):
        ar.replay(t, [0, 10], [0.1, 1e300], 280)


def test_fit_probe_refuses_bad_rows() -> None:
    x = np.zeros((4, 3), dtype=np.float32)
    with pytest.raises(ar.AegisError, match="failed has 3 entries; features has 4 rows"):
        ar.fit_probe(x, [0, 0, 1], ["a", "a", "b", "b"], [0.0, 0.1, 0.0, 0.1])
    x[1, 2] = np.nan
    with pytest.raises(ar.AegisError, match=r"features\[1, 2\] = NaN"):
        ar.fit_probe(x, [0, 0, 1, 1], ["a", "a", "b", "b"], [0.0, 0.1, 0.0, 0.1])
    with pytest.raises(ar.AegisError, match="rows disagree"):
        ar.fit_probe(np.zeros((2, 3), np.float32), [0, 1], ["a", "a"], [0.0, 0.1])
    with pytest.raises(ar.AegisError, match="kind"):
        ar.fit_probe(np.zeros((2, 3), np.float32), [0, 1], ["a", "b"], [0.0, 0.1], kind="svm")
