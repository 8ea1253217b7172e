"""A forward hook that feeds a layer's activations to a gate episode.

>>> from aegis_reflex.torch import tap
>>> hook = tap(policy, "model.vlm_with_expert.lm_expert.layers.15.self_attn.o_proj",
...            gate.episode())                                          # doctest: +SKIP
>>> action = policy.select_action(batch)    # each forward of the layer pushes a capture
>>> decision = hook.episode.decide(step)    # at the chunk boundary
>>> hook.episode = gate.episode()           # at the next reset
>>> hook.remove()

For SmolVLA the layer fires once per flow-matching step (ten per chunk), each
time with ``[1 × 50 × 720]``; the gate pools the executed positions of every
capture, as the probe's training features were pooled.

A tap feeds one gate episode, so the policy runs at batch 1: an output of
``[1 × positions × d]``, ``[positions × 1 × d]``, ``[1 × d]`` (one position per
forward, as a Linear layer gives) or ``[d]``. Any other batch is refused, naming
the layer and the shape, rather than read as positions of one episode.
"""

from __future__ import annotations

from typing import Any

from ._native import Episode


class Tap:
    """A registered hook; ``episode`` can be swapped at each reset."""

    def __init__(
        self, module: Any, layer_name: str, episode: Episode | None = None, record: bool = False
    ) -> None:
        layer = find_layer(module, layer_name)
        self.layer_name = layer_name
        self.episode = episode
        self.calls = 0
        self.record = record
        self.recorded: list[Any] = []
        self._handle = layer.register_forward_hook(self._hook)

    def _hook(self, _module: Any, _inputs: Any, output: Any) -> None:
        t = output[0] if isinstance(output, (tuple, list)) else output
        t = t.detach()
        if t.dtype.is_floating_point and t.dtype != _float32():
            t = t.float()
        shape = tuple(t.shape)
        if t.dim() == 3:
            # [1 × positions × d] (batch first, as SmolVLA's expert) or
            # [positions × 1 × d] (sequence first, as torch.nn.Transformer and ACT).
            if t.shape[0] == 1:
                t = t[0]
            elif t.shape[1] == 1:
                t = t[:, 0]
            else:
                raise ValueError(
                    f"{self.layer_name}: the layer's output {shape} has no batch dimension of 1 "
                    "([1 × positions × d] or [positions × 1 × d]); a tap feeds one episode, so "
                    "run the policy at batch 1, with one tap per episode"
                )
        elif t.dim() == 2:
            # [batch × d], as a Linear layer outputs: one position per forward.
            if t.shape[0] != 1:
                raise ValueError(
                    f"{self.layer_name}: the layer's output {shape} is [batch × d] with a batch "
                    f"of {shape[0]}; a tap feeds one episode, so run the policy at batch 1, "
                    "with one tap per episode"
                )
        elif t.dim() == 1:
            t = t[None]
        else:
            raise ValueError(
                f"{self.layer_name}: the layer's output {shape} has {t.dim()} dimensions; a tap "
                "reads [1 × positions × d], [positions × 1 × d], [1 × d] or [d]"
            )
        self.calls += 1
        if self.record:
            self.recorded.append(t.contiguous().cpu().numpy().copy())
        if self.episode is not None:
            try:
                self.episode.push_capture(t.contiguous())
            except (ValueError, TypeError) as e:
                raise type(e)(
                    f"{self.layer_name}: the layer's output {shape}, read as a capture of "
                    f"{t.shape[0]} positions × {t.shape[-1]} features for an episode of "
                    f"d = {self.episode.d}: {e}"
                ) from e

    def take(self) -> list[Any]:
        """The captures recorded since the last ``take`` (with ``record=True``),
        as float32 numpy arrays; ``aegis_reflex.pool`` turns them into a feature."""
        out, self.recorded = self.recorded, []
        return out

    def remove(self) -> None:
        """Unregisters the hook."""
        self._handle.remove()

    def __enter__(self) -> Tap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.remove()


def _float32() -> Any:
    import torch

    return torch.float32


def find_layer(module: Any, layer_name: str) -> Any:
    """``module.get_submodule(layer_name)``, or a ValueError naming the layer and the
    module's layers with the same last name."""
    try:
        return module.get_submodule(layer_name)
    except AttributeError as e:
        names = [n for n, _ in module.named_modules() if n]
        close = [n for n in names if n.split(".")[-1] == layer_name.split(".")[-1]][:5]
        hint = f"; layers with that last name: {', '.join(close)}" if close else ""
        raise ValueError(f"no layer {layer_name!r} in {type(module).__name__}{hint}") from e


def tap(
    module: Any, layer_name: str, episode: Episode | None = None, *, record: bool = False
) -> Tap:
    """Registers a forward hook on ``module.get_submodule(layer_name)`` that pushes
    every output of that layer into ``episode`` (float32, batch of one) and, with
    ``record=True``, keeps a copy for ``Tap.take`` (collecting probe features)."""
    return Tap(module, layer_name, episode, record)
