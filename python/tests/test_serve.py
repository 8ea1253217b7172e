"""``aegis serve`` with openpi's own client (PyPI's ``openpi-client``) and two tiny random-weight
SmolVLAs behind it, as LeRobot workers: the protocol, the gate's record, eight concurrent clients,
bad frames from a raw websocket, and SIGTERM.

Needs the Python environment of scripts/setup-python.sh (lerobot, openpi-client, websockets) and
the ``aegis`` binary; no network.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")


openpi_client = pytest.importorskip("openpi_client")
websockets_sync = pytest.importorskip("websockets.sync.client")
from openpi_client import msgpack_numpy  # noqa: E402
from openpi_client.websocket_client_policy import WebsocketClientPolicy  # noqa: E402

TAP = "model.vlm_with_expert.lm_expert.layers.3.self_attn.o_proj"
HORIZON = 30  # three answers of H = 10; t_min = 6, so the gate may fire first at step 10
D = 96  # the tiny SmolVLA's width at TAP
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


def observation(seed: int, **extra: Any) -> dict[str, Any]:
    """What openpi's LIBERO example client sends (its images padded to 224 × 224)."""
    rng = np.random.default_rng(seed)
    obs = {
        "observation/image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "observation/wrist_image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "observation/state": rng.standard_normal(8).astype(np.float32),
        "prompt": INSTRUCTION,
    }
    obs.update(extra)
    return obs


class Served:
    def __init__(self, process: subprocess.Popen[str], port: int, stderr: Path) -> None:
        self.process, self.port, self.stderr = process, port, stderr

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"


@pytest.fixture(scope="module")
def served(
    aegis_bin: Path,
    tiny_smolvla: Path,
    tiny_module: Any,
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[Served]:
    tmp = tmp_path_factory.mktemp("serve")
    tiny_module.tiny_probe(TAP, horizon=HORIZON, d=D).save(tmp / "probe.safetensors")
    tiny_module.constant_thresholds(-1.0).save(tmp / "thresholds.json")
    (tmp / "serve.toml").write_text(
        f"""
[server]
port = 0
max_batch = 8

[gate]
probe = "probe.safetensors"
thresholds = "thresholds.json"
horizon = {HORIZON}

[policies.weak]
backend = "lerobot"
path = "{tiny_smolvla}"
random_weights = true
n_action_steps = 10

[policies.strong]
backend = "lerobot"
path = "{tiny_smolvla}"
random_weights = true
n_action_steps = 10

[workers]
python = "{sys.executable}"
"""
    )
    stderr = tmp / "stderr.log"
    with stderr.open("w") as err:
        process = subprocess.Popen(
            [str(aegis_bin), "serve", "--config", str(tmp / "serve.toml")],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(process.stdout.readline()))  # type: ignore[union-attr]
    reader.start()
    reader.join(timeout=600)
    if not line or "listening on ws://" not in line[0]:
        process.kill()
        pytest.fail(f"aegis serve did not start: {line!r}\n{stderr.read_text()}")
    port = int(line[0].rsplit(":", 1)[1])
    served = Served(process, port, stderr)
    yield served
    if process.poll() is None:
        process.kill()
        process.wait()


def test_openpi_clients_get_gated_chunks_with_the_gates_record(served: Served) -> None:
    client = WebsocketClientPolicy(host="127.0.0.1", port=served.port)
    meta = client.get_server_metadata()["aegis"]
    assert (meta["tap"], meta["horizon"], meta["chunk"], meta["gated"]) == (TAP, HORIZON, 10, True)
    records = []
    for step in range(4):
        answer = client.infer(observation(step))
        actions = answer["actions"]
        assert actions.shape == (10, 7) and actions.dtype == np.float32
        assert np.all(np.isfinite(actions))
        records.append(answer["aegis"])
        assert answer["server_timing"]["infer_ms"] > 0
    # Every score is at least -1: the gate fires at the first eligible boundary (step 10) and
    # holds; the fourth answer is past T = 30, so it starts the connection's second episode.
    assert [r["mode"] for r in records] == ["weak", "strong", "strong", "weak"]
    assert [r["event"] for r in records] == [None, "fire", None, None]
    assert [r["step"] for r in records] == [0, 10, 20, 0]
    assert [r["episode"] for r in records] == [1, 1, 1, 2]
    assert all(0.0 <= r["score"] <= 1.0 for r in records)
    assert all(r["upper"] == pytest.approx(-1.0) for r in records)
    # A reset starts a new episode at once; the strong chunk differs from the weak one.
    again = client.infer(observation(0, **{"aegis/reset": True}))
    assert again["aegis"]["episode"] == 3 and again["aegis"]["step"] == 0
    first = client.infer(observation(1, **{"aegis/reset": True}))
    assert first["aegis"]["mode"] == "weak"


def test_eight_concurrent_clients_each_send_twenty_five_requests(served: Served) -> None:
    # crates/aegis-serve/tests/server.rs sends 8 x 100 to a scripted policy; here, real
    # SmolVLA workers behind the batching threads.
    errors: list[BaseException] = []
    counts = [0] * 8

    def run(c: int) -> None:
        try:
            client = WebsocketClientPolicy(host="127.0.0.1", port=served.port)
            for i in range(25):
                answer = client.infer(observation(1000 * c + i))
                assert answer["actions"].shape == (10, 7)
                assert answer["aegis"]["step"] == 10 * (i % 3)
                counts[c] += 1
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    start = time.perf_counter()
    threads = [threading.Thread(target=run, args=(c,)) for c in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - start
    assert not errors, errors
    assert counts == [25] * 8
    print(f"8 clients x 25 requests: {elapsed:.1f} s")


def _refused(served: Served, payload: bytes | str, want: str) -> None:
    """Sends ``payload`` after one good request; the answer is an error naming ``want`` and the
    connection then closes with a close frame."""
    from websockets.exceptions import ConnectionClosed

    with websockets_sync.connect(served.url, max_size=None, compression=None) as ws:
        msgpack_numpy.unpackb(ws.recv())
        ws.send(msgpack_numpy.packb(observation(7)))
        assert isinstance(ws.recv(), bytes)
        ws.send(payload)
        error = ws.recv()
        assert isinstance(error, str) and want in error, error
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv()
        assert closed.value.rcvd is not None, "no close frame"


def test_bad_frames_get_an_error_and_the_server_goes_on(served: Served) -> None:
    good = msgpack_numpy.packb(observation(3))
    _refused(served, good[: len(good) // 2], "not one msgpack value")
    _refused(
        served,
        msgpack_numpy.packb({**observation(3), "observation/exterior_image_1_left": 1}),
        "unknown key(s)",
    )
    _refused(
        served,
        msgpack_numpy.packb({**observation(3), "observation/state": np.zeros(8, np.int64)}),
        "observation/state",
    )
    _refused(
        served,
        msgpack_numpy.packb(
            {**observation(3), "observation/image": np.zeros((224, 224), np.uint8)}
        ),
        "observation/image: shape [224, 224]",
    )
    # A bin32 header declaring 4 GiB of bytes that never come.
    _refused(served, b"\x81\xa6prompt\xc6\xff\xff\xff\xff\x01\x02", "not one msgpack value")
    _refused(served, "a text frame", "binary msgpack")
    # A client that vanishes mid-episode: its socket shut, no close frame.
    with websockets_sync.connect(served.url, max_size=None, compression=None) as ws:
        ws.recv()
        ws.send(good)
        ws.recv()
        ws.socket.shutdown(socket.SHUT_RDWR)
    # The server still answers, with a fresh episode per connection.
    client = WebsocketClientPolicy(host="127.0.0.1", port=served.port)
    answer = client.infer(observation(3))
    assert answer["aegis"]["episode"] == 1 and answer["aegis"]["step"] == 0
    assert served.process.poll() is None


def test_sigterm_stops_the_server_and_its_workers(served: Served) -> None:
    children = [
        int(p.name)
        for p in Path("/proc").iterdir()
        if p.name.isdigit() and _ppid(p) == served.process.pid
    ]
    assert len(children) == 2, children  # the two LeRobot workers
    client = WebsocketClientPolicy(host="127.0.0.1", port=served.port)
    client.infer(observation(5))
    served.process.send_signal(signal.SIGTERM)
    assert served.process.wait(timeout=60) == 0
    assert "stopped" in served.stderr.read_text()
    for pid in children:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def _ppid(proc: Path) -> int:
    try:
        for line in (proc / "status").read_text().splitlines():
            if line.startswith("PPid:"):
                return int(line.split()[1])
    except OSError:
        pass
    return -1
