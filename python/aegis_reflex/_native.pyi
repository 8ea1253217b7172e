"""Type stubs of the native module (the Rust side of aegis_reflex)."""

from os import PathLike
from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str

class AegisError(ValueError):
    """An AEGIS input or setting is bad; the message names the file, field and value."""

class Probe:
    """A failure probe (MLP or linear) on pooled features."""

    @staticmethod
    def load(path: str | PathLike[str]) -> Probe: ...
    def save(self, path: str | PathLike[str]) -> None: ...
    @property
    def d(self) -> int: ...
    @property
    def kind(self) -> str: ...
    @property
    def tap(self) -> str: ...
    @property
    def pooling(self) -> dict[str, str]: ...
    @property
    def extra(self) -> dict[str, Any]: ...
    @property
    def report(self) -> dict[str, Any] | None: ...
    def score_batch(self, features: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...

class Thresholds:
    """Conformal threshold tables, shared and per stratum."""

    @staticmethod
    def load(path: str | PathLike[str]) -> Thresholds: ...
    def save(self, path: str | PathLike[str]) -> None: ...
    def to_json(self) -> str: ...
    @property
    def alpha(self) -> float: ...
    @property
    def bins(self) -> int: ...
    @property
    def q_low(self) -> float: ...
    @property
    def strata(self) -> list[str]: ...
    def table(self, stratum: str | None = None) -> tuple[list[float], list[float], list[int]]: ...

class Decision:
    """The gate's decision at one chunk boundary."""

    @property
    def step(self) -> int: ...
    @property
    def chunk(self) -> int: ...
    @property
    def score(self) -> float: ...
    @property
    def bin(self) -> int: ...
    @property
    def upper(self) -> float: ...
    @property
    def lower(self) -> float: ...
    @property
    def mode(self) -> str: ...
    @property
    def event(self) -> str | None: ...
    @property
    def fault(self) -> bool: ...

class Episode:
    """One episode's gate state: captures in, decisions out."""

    def push_capture(self, capture: Any) -> None: ...
    def push_capture_array(self, capture: npt.NDArray[np.float32]) -> None: ...
    def decide(self, step: int) -> Decision: ...
    def decide_score(self, step: int, score: float) -> Decision: ...
    def summary(self) -> dict[str, Any]: ...
    @property
    def next_step(self) -> int: ...
    @property
    def mode(self) -> str: ...
    @property
    def is_over(self) -> bool: ...
    @property
    def captures(self) -> int: ...
    @property
    def d(self) -> int: ...

class Gate:
    """A probe, its thresholds and the gate settings, checked against each other."""

    def __init__(
        self,
        probe: Probe,
        thresholds: Thresholds,
        horizon: int,
        chunk: int = 10,
        hold: int = 3,
        t_min_fraction: float = 0.20,
        k_max_fraction: float = 0.05,
        fault_policy: str = "infinite",
        cost_weak: float = 0.45,
        cost_probe: float = 0.0,
        cost_strong: float = 4.14,
    ) -> None: ...
    def episode(self, stratum: str | None = None) -> Episode: ...
    @property
    def t_min(self) -> int: ...
    @property
    def k_max(self) -> int: ...
    @property
    def horizon(self) -> int: ...
    @property
    def chunk(self) -> int: ...
    @property
    def costs(self) -> dict[str, float]: ...

def calibrate_csv(
    name: str,
    csv: bytes,
    alpha: float,
    bins: int,
    q_low: float,
    n_min: int | None,
    signal: str,
) -> Thresholds: ...
def replay(
    thresholds: Thresholds,
    steps: npt.NDArray[np.int64],
    scores: npt.NDArray[np.float32],
    horizon: int,
    chunk: int = 10,
    hold: int = 3,
    stratum: str | None = None,
    t_min_fraction: float = 0.20,
    k_max_fraction: float = 0.05,
    fault_policy: str = "infinite",
) -> list[Decision]: ...
def analyze_tables(
    cells: str | tuple[str, bytes],
    scores: str | tuple[str, bytes] | None = None,
    traces: str | tuple[str, bytes] | None = None,
    out: str | None = None,
    boot: int = 10000,
    seed: int = 0,
    cluster_boot: int = 2000,
    redraws: int = 2000,
    alpha: float = 0.10,
    cost_weak: float = 0.45,
    cost_probe: float = 0.0,
    cost_strong: float = 4.14,
    parity_tolerance: tuple[float, float] = (0.95, 1.05),
) -> str: ...
def pool_captures(
    captures: list[npt.NDArray[np.float32]],
    chunk: int = 10,
    select: str = "all",
    positions: str = "executed",
) -> npt.NDArray[np.float32]: ...
def _read_capture(t: Any, via: str) -> npt.NDArray[np.float32] | None: ...
def audit_table(path: str | None = None, json: str | None = None) -> str: ...
def fit_probe_rows(
    features: npt.NDArray[np.float32],
    failed: npt.NDArray[np.bool_],
    episodes: list[str],
    fractions: npt.NDArray[np.float64],
    kind: str,
    hidden: int,
    early_window: float,
    split: list[float],
    epochs: int,
    patience: int,
    learning_rate: float,
    weight_decay: float,
    seed: int,
    tap: str,
    extra_json: str,
) -> Probe: ...
def write_episode_log(path: str | PathLike[str], fields: dict[str, Any]) -> None: ...
def read_episode_log(path: str | PathLike[str]) -> dict[str, Any]: ...
