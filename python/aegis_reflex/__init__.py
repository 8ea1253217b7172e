"""AEGIS for Python: a runtime backup reflex for robot policies.

The gate inside your policy's loop (``Gate``, ``Episode``), probes and thresholds
from your own features (``fit_probe``, ``calibrate``), what the gate would have
done on a logged trace (``replay``), and the pre-registered analysis and the
published-table audit on DataFrames (``analyze``, ``audit``). Everything runs in
the same Rust code as the ``aegis`` command line, so the numbers agree.

>>> import aegis_reflex as ar
>>> probe = ar.Probe.load("probe.safetensors")                  # doctest: +SKIP
>>> thresholds = ar.Thresholds.load("thresholds.json")         # doctest: +SKIP
>>> gate = ar.Gate(probe, thresholds, horizon=280)             # doctest: +SKIP
>>> ep = gate.episode()                                        # doctest: +SKIP
>>> ep.push_capture(capture)           # [positions × d] float32, numpy or torch
>>> decision = ep.decide(step=0)       # Decision(step, score, upper, lower, mode, event)
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from . import _native
from ._native import AegisError, Decision, Episode, Gate, Probe, Thresholds
from ._tables import Table, _columns, table_arg, to_csv_bytes

__all__ = [
    "AegisError",
    "Decision",
    "Episode",
    "Gate",
    "Probe",
    "Thresholds",
    "analyze",
    "audit",
    "calibrate",
    "fit_probe",
    "pool",
    "replay",
]
__version__: str = _native.__version__


def calibrate(
    scores: Table,
    alpha: float = 0.10,
    bins: int = 10,
    q_low: float = 0.5,
    stratum: str | Sequence[str] | np.ndarray | None = None,
    *,
    n_min: int | None = None,
    signal: str = "probe",
) -> Thresholds:
    """Split-conformal, time-varying thresholds (design §3.2), as ``aegis calibrate``.

    ``scores`` has the columns of the command line's step-score table:
    ``episode``, ``fraction`` (t/T in [0, 1]), ``score``, and optionally ``task``,
    ``stratum``, ``label`` (rows with 1, failed episodes, are skipped) and
    ``signal`` (only rows equal to ``signal`` are used). ``stratum`` is the name
    of the column holding each row's stratum, or one stratum per row; by
    default the ``stratum`` column is used when there is one.
    """
    if isinstance(scores, (str, os.PathLike)):
        with open(scores, "rb") as f:
            name, data = os.fspath(scores), f.read()
    else:
        if stratum is not None:
            cols = dict(_columns(scores, "scores"))
            if isinstance(stratum, str):
                if stratum not in cols:
                    raise ValueError(
                        f"stratum={stratum!r} is not a column (the table has: {', '.join(cols)})"
                    )
                cols["stratum"] = cols.pop(stratum)
            else:
                cols["stratum"] = np.asarray(stratum)
            scores = cols
        name, data = "<scores>", to_csv_bytes(scores, "scores")
    return _native.calibrate_csv(name, data, alpha, bins, q_low, n_min, signal)


def pool(
    captures: Sequence[Any],
    chunk: int = 10,
    *,
    select: str = "all",
    positions: str = "executed",
) -> np.ndarray:
    """One chunk's tap captures pooled into the feature ``h_c`` the gate scores,
    by the gate's own pooler: the mean over the selected captures (``"all"`` or
    the ``"last"``) of their first ``chunk`` positions (``"executed"``) or of
    every position (``"all"``). Use it to collect ``fit_probe``'s features."""
    from ._arrays import as_capture

    return _native.pool_captures([as_capture(c) for c in captures], chunk, select, positions)


def replay(
    thresholds: Thresholds,
    steps: Any,
    scores: Any,
    horizon: int,
    chunk: int = 10,
    hold: int = 3,
    *,
    stratum: str | None = None,
    t_min_fraction: float = 0.20,
    k_max_fraction: float = 0.05,
    fault_policy: str = "infinite",
) -> list[Decision]:
    """What the gate (design §3.5) decides at each boundary of a logged trace,
    as ``aegis gate replay``: ``steps`` are the boundaries 0, H, 2H, … in order,
    ``scores`` the weak policy's probe scores there (NaN or inf: a fault)."""
    steps_a = np.asarray(steps)
    if steps_a.dtype.kind not in "iu":
        if (
            steps_a.dtype.kind == "f"
            and np.all(np.isfinite(steps_a))
            and np.all(steps_a == np.round(steps_a))
        ):
            steps_a = steps_a.astype(np.int64)
        else:
            raise TypeError(f"steps must be integers, got dtype {steps_a.dtype}")
    wide = np.asarray(scores, dtype=np.float64)
    with np.errstate(over="ignore"):
        narrow = wide.astype(np.float32)
    overflow = np.isfinite(wide) & ~np.isfinite(narrow)
    if overflow.any():
        i = int(np.argmax(overflow))
        raise ValueError(f"scores[{i}] = {wide[i]}: out of float32 range")
    return _native.replay(
        thresholds,
        np.ascontiguousarray(steps_a, dtype=np.int64),
        np.ascontiguousarray(narrow),
        horizon,
        chunk,
        hold,
        stratum,
        t_min_fraction,
        k_max_fraction,
        fault_policy,
    )


def analyze(
    cells: Table | str | os.PathLike[str],
    scores: Table | str | os.PathLike[str] | None = None,
    traces: Table | str | os.PathLike[str] | None = None,
    out: str | os.PathLike[str] | None = None,
    boot: int = 10_000,
    seed: int = 0,
    *,
    cluster_boot: int = 2_000,
    redraws: int = 2_000,
    alpha: float = 0.10,
    cost_weak: float = 0.45,
    cost_probe: float = 0.0,
    cost_strong: float = 4.14,
    parity_tolerance: tuple[float, float] = (0.95, 1.05),
) -> dict[str, Any]:
    """The pre-registered analysis of design §6, as ``aegis analyze``: returns the
    ``summary.json`` document as a dict and, with ``out``, writes the whole
    report (tables, figures, ``report.html``, ``summary.json``) there.

    Each table is a path, a pandas DataFrame or a dict of columns, with the
    command line's columns (``docs/protocol.md``). ``cost_weak``, ``cost_probe``
    and ``cost_strong`` are the compute units per step (``--cost-weak`` …), and
    ``parity_tolerance`` the budget-parity band (``--parity-tolerance``)."""
    text = _native.analyze_tables(
        table_arg(cells, "cells"),
        None if scores is None else table_arg(scores, "scores"),
        None if traces is None else table_arg(traces, "traces"),
        None if out is None else os.fspath(out),
        boot,
        seed,
        cluster_boot,
        redraws,
        alpha,
        cost_weak,
        cost_probe,
        cost_strong,
        (float(parity_tolerance[0]), float(parity_tolerance[1])),
    )
    return json.loads(text)


def audit(table: str | os.PathLike[str] | Mapping[str, Any]) -> dict[str, Any]:
    """Checks a published RTR table for internal consistency (``aegis audit``):
    a TOML file (``docs/audit.md``) or the same document as a dict."""
    if isinstance(table, (str, os.PathLike)):
        return json.loads(_native.audit_table(path=os.fspath(table)))
    if isinstance(table, Mapping):
        return json.loads(_native.audit_table(json=json.dumps(table)))
    raise TypeError(f"audit: expected a path or a dict, got {type(table).__name__}")


def fit_probe(
    features: Any,
    labels: Any,
    episodes: Any,
    fractions: Any,
    kind: str = "mlp",
    *,
    hidden: int = 256,
    early_window: float = 0.30,
    split: tuple[float, float, float] = (0.70, 0.15, 0.15),
    epochs: int = 400,
    patience: int = 60,
    learning_rate: float = 1e-3,
    weight_decay: float = 1e-4,
    seed: int = 0,
    tap: str = "",
    chunk: int | None = None,
    horizon: int | None = None,
) -> Probe:
    """A failure probe fitted on your own pooled features with the runner's recipe.

    ``features`` is ``[n × d]`` (one pooled feature per chunk boundary, numpy or
    torch), ``labels`` the outcome of each row's episode (1/True: failed),
    ``episodes`` each row's episode id and ``fractions`` its t/T. The episodes
    are split train/validation/test at the trajectory level, stratified by
    outcome; only boundaries with ``fraction <= early_window`` are read; the
    loss is class-weighted BCE with AdamW, stopped early on the validation
    AUROC. ``probe.report`` holds the test split's early-window AUROC and its
    DeLong interval. Calibrate the thresholds (``calibrate``) on episodes
    outside all three parts, as the runner does with the calibration share of
    its four-part ``probe.split``. ``chunk`` and ``horizon``, when given, are recorded in the
    probe so that ``Gate`` refuses a configuration that differs.
    """
    from ._arrays import as_numpy

    x = as_numpy(features)
    if x.dtype != np.float32:
        if x.dtype.kind != "f":
            raise TypeError(f"features must be floating point, got dtype {x.dtype}")
        x = x.astype(np.float32)
    if x.ndim != 2:
        raise ValueError(f"features are [n × d], got shape {tuple(x.shape)}")
    y = as_numpy(labels)
    if y.dtype != np.bool_:
        if not np.all(np.isin(y, (0, 1))):
            raise ValueError("labels are 0/1 (or bool): 1 marks a failed episode")
        y = y.astype(bool)
    frac = np.asarray(as_numpy(fractions), dtype=np.float64)
    ids = [str(e) for e in np.asarray(episodes).tolist()]
    extra = {}
    if chunk is not None:
        extra["chunk"] = int(chunk)
    if horizon is not None:
        extra["horizon"] = int(horizon)
    if not all(math.isfinite(s) for s in split):
        raise ValueError(f"split = {split}: shares must be finite")
    return _native.fit_probe_rows(
        np.ascontiguousarray(x),
        np.ascontiguousarray(y),
        ids,
        np.ascontiguousarray(frac),
        kind,
        hidden,
        early_window,
        [float(s) for s in split],
        epochs,
        patience,
        learning_rate,
        weight_decay,
        seed,
        tap,
        json.dumps(extra),
    )
