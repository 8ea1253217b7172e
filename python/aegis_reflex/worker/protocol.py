"""The worker protocol: frames, arrays and the call loop.

A frame is a little-endian ``uint32`` byte count and one msgpack value. Arrays
travel as maps ``{b"__ndarray__": True, b"data": bytes, b"dtype": str,
b"shape": [...]}``, the layout of openpi's ``msgpack_numpy``, so the runner has
one codec for its workers and for openpi servers. Only plain msgpack data is
decoded: no pickle, no object arrays.

The worker writes a hello frame first (``{"aegis_worker": PROTOCOL, ...}``), then
answers each request ``{"id", "call", "args"}`` with ``{"id", "ok": value}`` or
``{"id", "error": {"type", "message", "traceback"}}``, in order, until stdin
closes.
"""

from __future__ import annotations

import logging
import os
import platform
import struct
import sys
import traceback
from collections.abc import Callable
from typing import Any, BinaryIO

import msgpack
import numpy as np

PROTOCOL = 1
MAX_FRAME = 256 << 20

log = logging.getLogger("aegis_reflex.worker")


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in ("V", "O", "c", "U", "S"):
            raise TypeError(f"arrays of dtype {obj.dtype} cannot be sent")
        arr = np.ascontiguousarray(obj)
        return {
            b"__ndarray__": True,
            b"data": arr.tobytes(),
            b"dtype": arr.dtype.str,
            b"shape": list(arr.shape),
        }
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} cannot be sent over the worker protocol")


def _unpack_hook(obj: dict[Any, Any]) -> Any:
    flag = obj.get(b"__ndarray__", obj.get("__ndarray__"))
    if flag is True:

        def field(k: str) -> Any:
            return obj[k.encode()] if k.encode() in obj else obj[k]

        dtype = np.dtype(field("dtype"))
        if dtype.kind in ("V", "O", "c", "U", "S"):
            raise ValueError(f"arrays of dtype {dtype} are refused")
        shape = tuple(int(d) for d in field("shape"))
        data = field("data")
        want = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if len(data) != want:
            raise ValueError(
                f"an array of shape {shape} and dtype {dtype} needs {want} bytes, got {len(data)}"
            )
        # A writable copy: numpy, torch and MuJoCo calls may write into what they are given.
        return np.frombuffer(data, dtype=dtype).reshape(shape).copy()
    return obj


def pack(value: Any) -> bytes:
    """One msgpack value, numpy arrays as openpi packs them."""
    return msgpack.packb(value, default=_pack_default, use_bin_type=True)


def unpack(data: bytes) -> Any:
    """The value ``pack`` wrote; arrays come back as writable copies."""
    return msgpack.unpackb(data, object_hook=_unpack_hook, raw=False, strict_map_key=False)


def write_frame(out: BinaryIO, value: Any) -> None:
    body = pack(value)
    if len(body) > MAX_FRAME:
        raise ValueError(f"a frame of {len(body)} bytes is over the {MAX_FRAME} allowed")
    out.write(struct.pack("<I", len(body)))
    out.write(body)
    out.flush()


def _read_exact(inp: BinaryIO, n: int) -> bytes | None:
    chunks = []
    got = 0
    while got < n:
        b = inp.read(n - got)
        if not b:
            if got == 0:
                return None
            raise EOFError(f"the pipe closed inside a frame ({got} of {n} bytes)")
        chunks.append(b)
        got += len(b)
    return b"".join(chunks)


def read_frame(inp: BinaryIO) -> Any | None:
    """The next frame's value, or ``None`` when the pipe closed between frames."""
    head = _read_exact(inp, 4)
    if head is None:
        return None
    (n,) = struct.unpack("<I", head)
    if n > MAX_FRAME:
        raise ValueError(f"a frame of {n} bytes announced, over the {MAX_FRAME} allowed")
    body = _read_exact(inp, n)
    if body is None:
        raise EOFError("the pipe closed before a frame's body")
    return unpack(body)


class Worker:
    """The backends of one runner thread and the calls that reach them."""

    def __init__(self) -> None:
        self.env: Any = None
        self.policies: dict[str, Any] = {}
        self.calls: dict[str, Callable[[dict[str, Any]], Any]] = {
            "ping": lambda a: {"pong": True},
            "echo": lambda a: a,
            "env.open": self.env_open,
            "env.reset": lambda a: self._env().reset(int(a["task"]), int(a["seed"])),
            "env.step": lambda a: self._env().step(np.asarray(a["action"], dtype=np.float32)),
            "env.snapshot": lambda a: self._env().snapshot(),
            "env.restore": lambda a: self._env().restore(a["state"]),
            "policy.load": self.policy_load,
            "policy.reset": lambda a: self._policy(a).reset(),
            "policy.infer": lambda a: self._policy(a).infer(
                a["observation"], a.get("noise"), a.get("tap")
            ),
            "policy.infer_batch": lambda a: {"items": self._policy(a).infer_batch(a["items"])},
        }

    def env_open(self, args: dict[str, Any]) -> Any:
        backend = args.pop("backend", "libero")
        if backend != "libero":
            raise ValueError(f"unknown environment backend {backend!r}; this worker has 'libero'")
        from .libero_env import LiberoEnv

        self.env = LiberoEnv(**args)
        return self.env.info()

    def policy_load(self, args: dict[str, Any]) -> Any:
        role = str(args.pop("role"))
        backend = args.pop("backend", "lerobot")
        if backend != "lerobot":
            raise ValueError(f"unknown policy backend {backend!r}; this worker has 'lerobot'")
        from .lerobot_policy import LeRobotPolicy

        self.policies[role] = LeRobotPolicy(role=role, **args)
        return self.policies[role].info()

    def _env(self) -> Any:
        if self.env is None:
            raise RuntimeError("no environment: call env.open first")
        return self.env

    def _policy(self, args: dict[str, Any]) -> Any:
        role = str(args["role"])
        if role not in self.policies:
            raise RuntimeError(f"no policy {role!r} loaded (loaded: {sorted(self.policies)})")
        return self.policies[role]

    def handle(self, request: Any) -> dict[str, Any]:
        rid = request.get("id") if isinstance(request, dict) else None
        try:
            if not isinstance(request, dict) or "call" not in request:
                kind = type(request).__name__
                raise ValueError(f"a request must be a map with `call`, got {kind}")
            call = request["call"]
            fn = self.calls.get(call)
            if fn is None:
                raise ValueError(f"unknown call {call!r}; known: {sorted(self.calls)}")
            args = request.get("args") or {}
            return {"id": rid, "ok": fn(dict(args))}
        except Exception as e:  # every failure goes back to the runner, named
            return {
                "id": rid,
                "error": {
                    "type": type(e).__name__,
                    "message": str(e),
                    "traceback": traceback.format_exc(limit=20),
                },
            }


def serve(inp: BinaryIO, out: BinaryIO, worker: Worker | None = None) -> int:
    """Answers requests from ``inp`` on ``out`` until ``inp`` closes."""
    from aegis_reflex import __version__

    w = worker or Worker()
    write_frame(
        out,
        {
            "aegis_worker": PROTOCOL,
            "package": f"aegis-reflex {__version__}",
            "python": platform.python_version(),
            "pid": os.getpid(),
        },
    )
    while True:
        request = read_frame(inp)
        if request is None:
            return 0
        write_frame(out, w.handle(request))


def main() -> int:
    """Entry point: keeps the protocol on private copies of fd 0 and 1, and
    points fd 1 at stderr, so that whatever a library prints cannot corrupt a frame."""
    logging.basicConfig(
        stream=sys.stderr, level=logging.INFO, format="%(asctime)s %(name)s %(message)s"
    )
    proto_in = os.fdopen(os.dup(0), "rb", buffering=0)
    proto_out = os.fdopen(os.dup(1), "wb", buffering=0)
    os.dup2(2, 1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    sys.stdout = sys.stderr
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    log.info("aegis worker %d started (Python %s)", os.getpid(), platform.python_version())
    return serve(proto_in, proto_out)
