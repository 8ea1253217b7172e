"""The Python functions give the command line's numbers, value for value."""

from __future__ import annotations

import copy
import csv
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomllib
from conftest import EXAMPLES

import aegis_reflex as ar

CALIBRATION = EXAMPLES / "replay" / "calibration.csv"
THRESHOLDS = EXAMPLES / "replay" / "thresholds.json"
TRACE = EXAMPLES / "replay" / "trace.csv"


def without_source(doc: dict) -> dict:
    doc = copy.deepcopy(doc)
    doc["source"].pop("scores")
    return doc


def test_calibrate_equals_the_cli_from_a_path_a_dataframe_and_a_dict(cli, tmp_path: Path) -> None:
    out = tmp_path / "cli.json"
    cli("calibrate", "--scores", CALIBRATION, "--out", out)
    expected = json.loads(out.read_text())
    from_path = ar.calibrate(CALIBRATION)
    from_frame = ar.calibrate(pd.read_csv(CALIBRATION))
    frame = pd.read_csv(CALIBRATION)
    from_dict = ar.calibrate({c: frame[c].to_numpy() for c in frame.columns})
    assert json.loads(from_path.to_json()) == expected  # the same file, the same name
    for t in (from_frame, from_dict):
        assert without_source(json.loads(t.to_json())) == without_source(expected)
    saved = tmp_path / "py.json"
    from_path.save(saved)
    assert saved.read_text() == out.read_text()  # byte for byte


def test_calibrate_settings_and_a_stratum_column(cli, tmp_path: Path) -> None:
    out = tmp_path / "cli.json"
    cli(
        "calibrate",
        "--scores",
        CALIBRATION,
        "--alpha",
        "0.2",
        "--bins",
        "5",
        "--q-low",
        "0.4",
        "--out",
        out,
    )
    ours = ar.calibrate(pd.read_csv(CALIBRATION), alpha=0.2, bins=5, q_low=0.4)
    assert without_source(json.loads(ours.to_json())) == without_source(json.loads(out.read_text()))
    # The strata given under another column name, or per row, are the same tables.
    frame = pd.read_csv(CALIBRATION).rename(columns={"stratum": "difficulty"})
    by_name = ar.calibrate(frame, stratum="difficulty")
    by_rows = ar.calibrate(frame.drop(columns="difficulty"), stratum=frame["difficulty"].to_numpy())
    base = ar.calibrate(pd.read_csv(CALIBRATION))
    for t in (by_name, by_rows):
        assert t.strata == base.strata
        for s in base.strata:
            assert t.table(s) == base.table(s)


def read_trace() -> tuple[list[int], list[float]]:
    with open(TRACE) as f:
        rows = list(csv.DictReader(f))
    return [int(r["step"]) for r in rows], [float(r["score"]) for r in rows]


@pytest.mark.parametrize("stratum", [None, "hard"])
def test_replay_equals_the_cli(cli, tmp_path: Path, stratum: str | None) -> None:
    out = tmp_path / "replay.json"
    args = [
        "gate",
        "replay",
        "--thresholds",
        THRESHOLDS,
        "--trace",
        TRACE,
        "--horizon",
        280,
        "--out",
        out,
    ]
    if stratum:
        args += ["--stratum", stratum]
    cli(*args)
    expected = json.loads(out.read_text())["decisions"]
    steps, scores = read_trace()
    ours = ar.replay(ar.Thresholds.load(THRESHOLDS), steps, scores, horizon=280, stratum=stratum)
    assert len(ours) == len(expected)
    for d, e in zip(ours, expected, strict=True):
        assert d.step == e["step"] and d.mode == e["mode"] and d.event == e["event"]
        assert d.bin == e["bin"] and d.fault == e["fault"]
        for key in ("score", "upper", "lower"):
            # JSON writes non-finite values as "nan", "inf", "-inf".
            want = np.float32(e[key])
            got = np.float32(getattr(d, key))
            assert got == want or (np.isnan(got) and np.isnan(want)), (key, d.step)
    assert any(d.event == "fire" for d in ours)
    assert any(d.fault for d in ours)  # the example trace logs a fault


def normalised_summary(doc: dict) -> dict:
    """The summary without what names its inputs or its caller."""
    doc = copy.deepcopy(doc)
    doc.pop("inputs")
    for d in doc["deviations"]:
        d.pop("why")
    return doc


def test_analyze_on_dataframes_equals_the_cli(cli, tmp_path: Path) -> None:
    cells, scores = EXAMPLES / "analyze" / "cells.csv", EXAMPLES / "analyze" / "scores.csv"
    out = tmp_path / "cli"
    cli(
        "analyze",
        "--cells",
        cells,
        "--scores",
        scores,
        "--boot",
        400,
        "--cluster-boot",
        200,
        "--redraws",
        100,
        "--out",
        out,
    )
    expected = json.loads((out / "summary.json").read_text())
    ours = ar.analyze(
        pd.read_csv(cells),
        pd.read_csv(scores),
        boot=400,
        cluster_boot=200,
        redraws=100,
        out=tmp_path / "py",
    )
    assert normalised_summary(ours) == normalised_summary(expected)
    assert ours["inputs"]["cells"] == "<cells>"
    written = json.loads((tmp_path / "py" / "summary.json").read_text())
    assert written == ours
    assert (tmp_path / "py" / "report.html").stat().st_size > 10_000
    # From paths, the summary is the command line's but for the no-plan note.
    from_paths = ar.analyze(cells, scores, boot=400, cluster_boot=200, redraws=100)
    assert from_paths["inputs"] == expected["inputs"]


def test_audit_equals_the_cli_from_a_file_and_a_dict(cli, tmp_path: Path) -> None:
    table = EXAMPLES / "audit" / "paper_table.toml"
    out = tmp_path / "audit.json"
    # The paper's own table holds contradictions: the audit exits 3.
    done = cli("audit", "--table", table, "--out", out, status=3)
    expected = json.loads(out.read_text())
    assert ar.audit(table) == expected
    with open(table, "rb") as f:
        assert ar.audit(tomllib.load(f)) == expected
    assert "CONTRADICTION" in done.stdout and expected["contradictions"]


def test_analyze_takes_the_clis_cost_and_parity_options(cli, tmp_path: Path) -> None:
    cells = EXAMPLES / "analyze" / "cells.csv"
    flags = ["--cost-weak", 0.5, "--cost-probe", 0.01, "--cost-strong", 8.0]
    flags += ["--parity-tolerance", "0.9,1.1"]
    out = tmp_path / "cli"
    cli("analyze", "--cells", cells, "--boot", 200, "--redraws", 50, *flags, "--out", out)
    expected = json.loads((out / "summary.json").read_text())
    ours = ar.analyze(
        cells,
        boot=200,
        redraws=50,
        cost_weak=0.5,
        cost_probe=0.01,
        cost_strong=8.0,
        parity_tolerance=(0.9, 1.1),
    )
    assert ours["settings"]["costs"] == {"probe": 0.01, "strong": 8.0, "weak": 0.5}
    assert ours["settings"] == expected["settings"]
    assert normalised_summary(ours) == normalised_summary(expected)
