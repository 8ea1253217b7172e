"""The gate as a LeRobot policy: ``GatedPolicy(weak, strong, probe, thresholds, layer=…)``.

It has the surface of LeRobot's ``PreTrainedPolicy`` that an evaluation or robot loop calls
(``select_action``, ``predict_action_chunk``, ``reset``) and reads the same preprocessed batch.
At every chunk boundary it runs the weak policy with a forward hook on ``layer``, pushes each
environment's captures into that environment's gate episode, decides, and runs the strong
policy for the environments whose gate says strong (only those rows of the batch). On a
vector environment of batch N it keeps one gate episode per environment.

>>> import aegis_reflex as ar
>>> from aegis_reflex.lerobot import GatedPolicy
>>> gated = GatedPolicy(weak, strong, ar.Probe.load("probe.safetensors"),
...                     ar.Thresholds.load("thresholds.json"),
...                     layer="model.vlm_with_expert.lm_expert.layers.15.self_attn.o_proj",
...                     horizon=280)                                   # doctest: +SKIP
>>> gated.reset()                                                      # doctest: +SKIP
>>> action = gated.select_action(batch)     # [N × action_dim], as the weak policy's
>>> gated.summary()                         # one gate record per environment

With ``log_dir=``, ``gated.end_episode(success, task=…, seeds=…)`` writes each environment's
episode in the runner's files (``aegis_reflex.logs``: the episode log, a row of ``cells.csv``,
and for ``arm="A"`` the scores of ``scores.csv``), so that ``aegis analyze`` reads the
evaluation. ``arm="A"`` runs the weak policy alone with the gate in the shadow (it scores and
decides; nothing is handed over): the paired baseline for the same tasks and seeds.

The executed steps per chunk ``H`` are the weak policy's ``config.n_action_steps`` (set it to
the gate's chunk, 10 for the paper). Both policies must read the same preprocessed batch and
write actions in the same space (for LeRobot policies, the same normalisation statistics):
the batch the loop hands in goes to both.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ._native import Decision, Episode, Gate, Probe, Thresholds
from .logs import ARMS, EvalLog
from .torch import _float32, find_layer


def _rows(batch: dict[str, Any], rows: list[int], n: int) -> dict[str, Any]:
    """The batch's rows ``rows`` of ``n``: tensors and lists of length ``n`` are sliced,
    everything else (configuration-like values) is kept."""
    import torch

    out: dict[str, Any] = {}
    index = None
    for key, value in batch.items():
        if isinstance(value, torch.Tensor) and value.dim() > 0 and value.shape[0] == n:
            if index is None or index.device != value.device:
                index = torch.tensor(rows, device=value.device)
            out[key] = value.index_select(0, index)
        elif isinstance(value, (list, tuple)) and len(value) == n:
            out[key] = type(value)(value[i] for i in rows)
        else:
            out[key] = value
    return out


def _batch_size(batch: dict[str, Any]) -> int:
    import torch

    for value in batch.values():
        if isinstance(value, torch.Tensor) and value.dim() > 0:
            return int(value.shape[0])
    raise ValueError("the batch holds no tensor with a batch dimension")


class GatedPolicy:
    """A weak LeRobot policy backed up by a strong one where the gate fires.

    ``weak`` and ``strong`` are LeRobot policies (``predict_action_chunk(batch)`` returning
    ``[N × chunk × action_dim]``); ``probe`` and ``thresholds`` the gate's parts;
    ``layer`` the weak policy's tapped layer (its output is ``[N × positions × d]``, or
    ``[N × d]`` for one position per forward). ``horizon`` is the episode length ``T`` the
    thresholds were calibrated for; ``chunk`` defaults to ``weak.config.n_action_steps``;
    ``stratum`` picks the thresholds' table (its own, or the shared one it fell back to).
    ``log_dir`` is where :meth:`end_episode` writes the episodes (none: nothing is written);
    ``arm`` is ``"B"`` (gated) or ``"A"`` (the weak policy alone, the gate in the shadow).
    The remaining keywords go to ``Gate`` (``hold``, ``t_min_fraction``, ``k_max_fraction``,
    ``fault_policy``, the costs).
    """

    def __init__(
        self,
        weak: Any,
        strong: Any,
        probe: Probe,
        thresholds: Thresholds,
        *,
        layer: str,
        horizon: int,
        chunk: int | None = None,
        stratum: str | None = None,
        log_dir: str | Path | None = None,
        arm: str = "B",
        **gate_options: Any,
    ) -> None:
        if arm not in ARMS:
            raise ValueError(f"arm {arm!r}: 'B' (gated) or 'A' (the weak policy alone)")
        if chunk is None:
            chunk = getattr(getattr(weak, "config", None), "n_action_steps", None)
            if not isinstance(chunk, int):
                raise ValueError(
                    "chunk: the weak policy has no config.n_action_steps; pass chunk= (the "
                    "executed steps per chunk, the gate's H)"
                )
        self.weak = weak
        self.strong = strong
        self.layer = layer
        self.chunk = chunk
        self.stratum = stratum
        self.arm = arm
        self.gate = Gate(probe, thresholds, horizon=horizon, chunk=chunk, **gate_options)
        self.log = (
            None
            if log_dir is None
            else EvalLog(log_dir, self.gate, arm=arm, alpha=thresholds.alpha)
        )
        self._handle = find_layer(weak, layer).register_forward_hook(self._hook)
        self._episodes: list[Episode] = []
        self._decisions: list[list[Decision]] = []
        self._queue: deque[Any] = deque()
        self._step = 0
        self._capturing = False

    # -- the LeRobot surface ------------------------------------------------------------

    def reset(self) -> None:
        """Starts new episodes: the policies' own reset, fresh gate episodes (made at the
        next call, one per environment of its batch) and an empty action queue."""
        for policy in (self.weak, self.strong):
            reset = getattr(policy, "reset", None)
            if callable(reset):
                reset()
        self._episodes = []
        self._decisions = []
        self._queue.clear()
        self._step = 0

    def predict_action_chunk(
        self, batch: dict[str, Any], noise: Any = None, strong_noise: Any = None
    ) -> Any:
        """The chunk boundary at the current step: the weak chunk, with the rows whose gate
        decides strong replaced by the strong policy's chunk. ``noise`` goes to the weak
        policy (flow-matching noise, ``[N × chunk × max_action_dim]``), ``strong_noise`` to
        the strong one (the rows of the environments that take it)."""
        import torch

        n = _batch_size(batch)
        if not self._episodes:
            self._episodes = [self.gate.episode(self.stratum) for _ in range(n)]
            self._decisions = [[] for _ in range(n)]
        elif len(self._episodes) != n:
            raise ValueError(
                f"the batch has {n} environments, but this episode began with "
                f"{len(self._episodes)}: call reset() before a batch of another size"
            )
        step = self._step
        if step >= self.gate.horizon:
            raise ValueError(
                f"step {step}: the gate's episodes end at T = {self.gate.horizon}; call reset() "
                "when the environments reset"
            )
        self._capturing = True
        try:
            with torch.inference_mode():
                if noise is None:
                    chunk = self.weak.predict_action_chunk(batch)
                else:
                    chunk = self.weak.predict_action_chunk(batch, noise=noise)
        finally:
            self._capturing = False
        if any(ep.captures == 0 for ep in self._episodes):
            raise RuntimeError(
                f"the hook on {self.layer!r} never fired during the weak policy's chunk "
                "prediction: is it a layer of the action head?"
            )
        decisions = [ep.decide(step) for ep in self._episodes]
        for record, d in zip(self._decisions, decisions, strict=True):
            record.append(d)
        # Arm A: the gate decides in the shadow, the weak chunk is executed.
        strong_rows = [i for i, d in enumerate(decisions) if d.mode == "strong" and self.arm == "B"]
        if strong_rows:
            sub = _rows(batch, strong_rows, n)
            with torch.inference_mode():
                if strong_noise is None:
                    strong_chunk = self.strong.predict_action_chunk(sub)
                else:
                    strong_chunk = self.strong.predict_action_chunk(
                        sub, noise=strong_noise[strong_rows]
                    )
            rows_ok = strong_chunk.shape[0] == len(strong_rows)
            if not rows_ok or strong_chunk.shape[2:] != chunk.shape[2:]:
                raise RuntimeError(
                    f"the strong policy's chunk {tuple(strong_chunk.shape)} does not match the "
                    f"weak policy's {tuple(chunk.shape)} for {len(strong_rows)} environments"
                )
            if strong_chunk.shape[1] < self.chunk:
                raise RuntimeError(
                    f"the strong policy predicts {strong_chunk.shape[1]} actions, fewer than "
                    f"the {self.chunk} a chunk executes"
                )
            chunk = chunk.clone()
            width = min(chunk.shape[1], strong_chunk.shape[1])
            index = torch.tensor(strong_rows, device=chunk.device)
            chunk[index, :width] = strong_chunk[:, :width].to(chunk.dtype)
        self._step += self.chunk
        return chunk

    def select_action(self, batch: dict[str, Any], noise: Any = None) -> Any:
        """One action per environment, ``[N × action_dim]``: the next of the current chunk's
        ``H`` actions, and a new chunk boundary (``predict_action_chunk``) when they are spent."""
        if not self._queue:
            chunk = self.predict_action_chunk(batch, noise=noise)
            if chunk.shape[1] < self.chunk:
                raise RuntimeError(
                    f"the weak policy predicts {chunk.shape[1]} actions, fewer than the "
                    f"{self.chunk} a chunk executes"
                )
            self._queue.extend(chunk[:, : self.chunk].transpose(0, 1))
        return self._queue.popleft()

    # -- the gate's record ----------------------------------------------------------------

    def summary(self) -> list[dict[str, Any]]:
        """Per environment: the gate episode's summary (fires, strong and executed steps,
        compute, duty cycle, faults) with its decisions (step, score, mode, event)."""
        out = []
        for ep, decisions in zip(self._episodes, self._decisions, strict=True):
            s = dict(ep.summary())
            s["decisions"] = [
                {
                    "step": d.step,
                    "score": d.score,
                    "mode": d.mode,
                    "event": d.event,
                    "fault": d.fault,
                }
                for d in decisions
            ]
            out.append(s)
        return out

    def end_episode(
        self,
        success: Sequence[bool] | bool,
        *,
        task: Sequence[str] | str,
        seeds: Sequence[int] | int,
        steps: Sequence[int] | int | None = None,
        failure_modes: Sequence[str] | None = None,
    ) -> list[Path]:
        """Writes each environment's episode into ``log_dir`` (``aegis_reflex.logs``) and
        returns the logs' paths. ``success``, ``task``, ``seeds`` and ``steps`` are one per
        environment (or one for all); ``steps`` defaults to the actions handed out so far
        (give each environment's own when some finished early). Call :meth:`reset` after."""
        if self.log is None:
            raise ValueError("end_episode: this GatedPolicy has no log_dir")
        n = len(self._episodes)
        if n == 0:
            raise ValueError("end_episode: no episode has begun (no chunk was predicted)")

        def each(v: Any, name: str) -> list[Any]:
            if isinstance(v, (str, bool, int)):
                return [v] * n
            out = list(v)
            if len(out) != n:
                raise ValueError(f"end_episode: {name} has {len(out)} entries for {n} environments")
            return out

        executed = self._step - len(self._queue)
        steps_each = each(executed if steps is None else steps, "steps")
        modes = each(failure_modes if failure_modes is not None else [""] * n, "failure_modes")
        return [
            self.log.episode(
                record["decisions"],
                steps=int(k),
                success=bool(ok),
                task=name,
                seed=int(seed),
                failure_mode=mode,
            )
            for record, ok, name, seed, k, mode in zip(
                self.summary(),
                each(success, "success"),
                each(task, "task"),
                each(seeds, "seeds"),
                steps_each,
                modes,
                strict=True,
            )
        ]

    def remove(self) -> None:
        """Unregisters the hook on the weak policy's layer."""
        self._handle.remove()

    # -- the hook -------------------------------------------------------------------------

    def _hook(self, _module: Any, _inputs: Any, output: Any) -> None:
        if not self._capturing:
            return
        t = output[0] if isinstance(output, (tuple, list)) else output
        t = t.detach()
        if t.dtype.is_floating_point and t.dtype != _float32():
            t = t.float()
        n = len(self._episodes)
        shape = tuple(t.shape)
        if t.dim() == 3 and t.shape[0] == n:
            rows = [t[i] for i in range(n)]
        elif t.dim() == 2 and t.shape[0] == n:
            rows = [t[i : i + 1] for i in range(n)]
        else:
            raise ValueError(
                f"{self.layer}: the layer's output {shape} is not [N × positions × d] or "
                f"[N × d] for the batch of N = {n} environments"
            )
        for i, (ep, row) in enumerate(zip(self._episodes, rows, strict=True)):
            try:
                ep.push_capture(row.contiguous().cpu())
            except (ValueError, TypeError) as e:
                raise type(e)(
                    f"{self.layer}: environment {i}: the layer's output {shape}, read as "
                    f"{row.shape[0]} positions × {row.shape[-1]} features for an episode of "
                    f"d = {ep.d}: {e}"
                ) from e


__all__ = ["GatedPolicy"]
