"""Conversions of user arrays (numpy, torch, DLPack producers, lists) into what the
native module reads: C-contiguous float32 matrices, zero-copy where the memory allows."""

from __future__ import annotations

from typing import Any

import numpy as np


def as_numpy(x: Any) -> np.ndarray:
    """An ndarray view of ``x``: numpy as is, a torch tensor (or any DLPack
    producer) through ``numpy.from_dlpack`` after ``detach()`` and, off the CPU,
    ``cpu()``; anything else through ``numpy.asarray``."""
    if isinstance(x, np.ndarray):
        return x
    if hasattr(x, "__dlpack__"):
        if hasattr(x, "detach"):
            x = x.detach()
        device = getattr(x, "device", None)
        if device is not None and getattr(device, "type", "cpu") != "cpu":
            x = x.cpu()
        try:
            return np.from_dlpack(x)
        except (TypeError, RuntimeError, BufferError) as e:
            raise TypeError(
                f"cannot read a {type(x).__name__} of dtype {getattr(x, 'dtype', '?')} "
                f"through DLPack ({e}); convert it with tensor.float()"
            ) from e
    return np.asarray(x)


def as_capture(x: Any) -> np.ndarray:
    """A tap capture as a C-contiguous float32 ``[positions × d]`` matrix.

    A leading batch dimension of 1 is dropped; any other dtype than float32 is
    refused (TypeError) rather than silently cast, since a probe trained on
    float32 features reads float32."""
    a = as_numpy(x)
    if a.dtype != np.float32:
        raise TypeError(
            f"a capture must be float32, got {a.dtype}: convert with "
            "x.astype(numpy.float32) or tensor.float()"
        )
    if a.ndim == 3 and a.shape[0] == 1:
        a = a[0]
    if a.ndim != 2:
        raise ValueError(
            f"a capture is [positions × d] (or [1 × positions × d]), got shape {tuple(a.shape)}"
        )
    return np.ascontiguousarray(a)
