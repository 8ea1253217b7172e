"""An evaluation's episodes in the runner's files, so that ``aegis analyze`` reads them.

:class:`EvalLog` turns one gate episode (its decisions at every chunk boundary, the steps the
environment executed and the outcome) into what the runner writes for one of its own episodes:

- ``episodes/<task>__s<seed>__<arm>__d0.npz``, the per-episode log (docs/formats.md), written
  and checked by the same code as the runner's;
- a row of ``cells.csv``, the cell table of design §10.1 (``aegis analyze --cells``);
- for the weak policy alone (arm ``A``), its boundaries' scores in ``scores.csv``, the step-score
  table of design §10.2 (``aegis analyze --scores``, ``aegis calibrate --scores``).

Arm ``B`` is the gated policy; arm ``A`` is the weak policy alone with the gate run in the
shadow (it scores and decides, nothing is handed over), so that A and B on the same
``(task, seed)`` pairs are the paired comparison the analysis makes.

>>> log = EvalLog("eval-logs", gate, arm="B")                   # doctest: +SKIP
>>> log.episode(decisions, steps=212, success=True, task="spatial_03", seed=7)  # doctest: +SKIP
>>> # aegis analyze --cells eval-logs/cells.csv --scores eval-logs/scores.csv --out report
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ._native import Gate, read_episode_log, write_episode_log

ARMS = ("A", "B")
CELL_COLUMNS = (
    "task",
    "seed",
    "arm",
    "draw",
    "success",
    "steps",
    "horizon",
    "strong_steps",
    "fires",
    "halted",
    "compute",
    "alpha",
    "planned_strong_steps",
)
SCORE_COLUMNS = ("task", "episode", "label", "fraction", "score")
# A segment's end (the runner's codes): returned, cut by success, by T, by a terminal failure.
RETURNED, CUT_BY_SUCCESS, CUT_BY_HORIZON, CUT_BY_FAILURE = 0, 1, 2, 3
_TASK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def _append(path: Path, columns: Sequence[str], rows: list[dict[str, Any]]) -> None:
    new = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns), lineterminator="\n")
        if new:
            w.writeheader()
        w.writerows(rows)


def episode_fields(
    decisions: Sequence[dict[str, Any]],
    *,
    steps: int,
    success: bool,
    task: str,
    seed: int,
    arm: str,
    gate: Gate,
    alpha: float,
    failure_mode: str = "",
) -> dict[str, Any]:
    """The episode log's fields for one gate episode: ``decisions`` are its boundaries in order
    (``step``, ``score``, ``mode``, ``event``, ``fault``) and ``steps`` the steps the
    environment executed. Boundaries at or past ``steps`` were never executed and are dropped.
    Under arm ``A`` nothing was handed over, whatever the gate decided."""
    if arm not in ARMS:
        raise ValueError(f"arm {arm!r}: an evaluation logs arm 'A' (weak alone) or 'B' (gated)")
    horizon, h = gate.horizon, gate.chunk
    if not 0 < steps <= horizon:
        raise ValueError(f"steps = {steps}: an episode executes 1 to T = {horizon} steps")
    if not _TASK.match(task):
        raise ValueError(f"task {task!r}: letters, digits, '_', '.' and '-' only")
    gated = arm == "B"
    executed = [d for d in decisions if d["step"] < steps]
    trace = [math.nan] * steps
    strong = [False] * steps
    handoffs: list[int] = []
    returns: list[int] = []
    segments: list[int] = []
    ends: list[int] = []
    faults: list[int] = []
    strong_chunks = 0
    halted = False
    for d in executed:
        t = d["step"]
        for s in range(t, min(t + h, steps)):
            trace[s] = float(d["score"])
        if d.get("fault"):
            faults.append(t)
        if d["event"] == "halt":
            halted = True
        if not gated:
            continue
        if d["event"] == "fire":
            handoffs.append(t)
            segments.append(0)
        elif d["event"] == "deescalate" and segments:
            returns.append(t)
            ends.append(RETURNED)
        if d["mode"] == "strong":
            strong_chunks += 1
            segments[-1] += 1
            for s in range(t, min(t + h, steps)):
                strong[s] = True
    if len(ends) < len(segments):
        ends.append(
            CUT_BY_SUCCESS if success else CUT_BY_HORIZON if steps >= horizon else CUT_BY_FAILURE
        )
    costs = gate.costs
    n = len(executed)
    strong_steps = sum(strong)
    return {
        "phase": "eval",
        "task": task,
        "seed": int(seed),
        "arm": arm,
        "alpha": float(alpha),
        "success": bool(success),
        "halted": halted,
        "failure_mode": "" if success else failure_mode,
        "steps": steps,
        "horizon": horizon,
        "fires": len(handoffs),
        "strong_steps": strong_steps,
        "strong_chunks": strong_chunks,
        "weak_chunks": n,
        "compute": n * (costs["weak"] + costs["probe"]) + strong_chunks * costs["strong"],
        "planned_strong_steps": strong_steps,
        "eligible_boundaries": sum(
            1 for d in executed if d["step"] >= gate.t_min and d["mode"] == "weak"
        ),
        "signal_trace": trace,
        "source_is_strong": strong,
        "handoff_steps": handoffs,
        "return_steps": returns,
        "segment_chunks": segments,
        "segment_ends": ends,
        "fault_steps": faults,
        "boundary_steps": [d["step"] for d in executed],
        "probe": [float(d["score"]) for d in executed],
        # The complementary signals are the runner's; an evaluation does not compute them.
        "chunk_delta": [math.nan] * n,
        "stac_var": [math.nan] * n,
        "mad_k": [math.nan] * n,
    }


class EvalLog:
    """A directory of an evaluation's episodes: ``episodes/*.npz``, ``cells.csv`` and (arm A)
    ``scores.csv``. A ``(task, seed, arm)`` logged twice is refused, as the cell table would
    refuse it."""

    def __init__(self, directory: str | Path, gate: Gate, *, arm: str, alpha: float) -> None:
        if arm not in ARMS:
            raise ValueError(f"arm {arm!r}: an evaluation logs arm 'A' (weak alone) or 'B' (gated)")
        self.directory = Path(directory)
        self.gate, self.arm, self.alpha = gate, arm, alpha
        (self.directory / "episodes").mkdir(parents=True, exist_ok=True)

    def episode(
        self,
        decisions: Sequence[dict[str, Any]],
        *,
        steps: int,
        success: bool,
        task: str,
        seed: int,
        failure_mode: str = "",
    ) -> Path:
        """Writes one episode (its log, its cell row, and for arm A its scores); returns the
        log's path."""
        fields = episode_fields(
            decisions,
            steps=steps,
            success=success,
            task=task,
            seed=seed,
            arm=self.arm,
            gate=self.gate,
            alpha=self.alpha,
            failure_mode=failure_mode,
        )
        path = self.directory / "episodes" / f"{task}__s{int(seed):06d}__{self.arm}__d0.npz"
        if path.exists():
            raise FileExistsError(
                f"{path}: task {task!r}, seed {seed}, arm {self.arm} is logged already"
            )
        write_episode_log(path, fields)
        row = {k: fields[k] for k in CELL_COLUMNS if k in fields}
        row.update(draw=0, success=int(success), halted=int(fields["halted"]))
        _append(self.directory / "cells.csv", CELL_COLUMNS, [row])
        if self.arm == "A":
            label = 0 if success else 1
            _append(
                self.directory / "scores.csv",
                SCORE_COLUMNS,
                [
                    {
                        "task": task,
                        "episode": f"{task}__s{int(seed):06d}",
                        "label": label,
                        "fraction": step / fields["horizon"],
                        "score": score,
                    }
                    for step, score in zip(fields["boundary_steps"], fields["probe"], strict=True)
                    if math.isfinite(score)
                ],
            )
        return path


__all__ = ["EvalLog", "episode_fields", "read_episode_log", "write_episode_log"]
