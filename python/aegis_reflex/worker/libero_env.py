"""LIBERO (hf-libero, robosuite 1.4, MuJoCo) behind the worker's environment interface.

`LiberoEnv` runs the LIBERO-Spatial tasks the way LeRobot 0.7.1's LIBERO wrapper does (same
init states, seeding, settle steps, cameras, image flip and 8-value state) and adds what the
runner needs: keyed resets, rendering only every N steps, and bit-exact snapshot/restore.
docs/libero.md describes every choice; scripts/setup-libero.sh installs the assets and the
init states this module reads.

This module imports nothing beyond numpy at import time: LIBERO, robosuite and MuJoCo are
imported by the first `LiberoEnv`, after `MUJOCO_GL` (default `egl`) and `LIBERO_CONFIG_PATH`
are set. It never writes to stdout (the worker's stdout carries the protocol): whatever
LIBERO and robosuite print goes to stderr.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import logging
import math
import os
import sys
import warnings
from collections import OrderedDict
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

__all__ = ["LiberoEnv", "libero_home"]

log = logging.getLogger(__name__)

#: Episode length per suite (LeRobot's TASK_SUITE_MAX_STEPS).
HORIZONS = {"libero_spatial": 280, "libero_object": 280, "libero_goal": 300, "libero_10": 520}
#: No-op actions run after the init state is set, not counted as steps (LeRobot's num_steps_wait).
SETTLE_STEPS = 10
SETTLE_ACTION = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)
ACTION_DIM = 7
#: (our name, robosuite camera) in LeRobot's order: image, image2.
CAMERAS = (("agentview", "agentview"), ("eye_in_hand", "robot0_eye_in_hand"))
STATE_FIELDS = (("eef_pos", 3), ("eef_axis_angle", 3), ("gripper_qpos", 2))
#: Robosuite envs kept alive (construction takes seconds; each holds a GL context and a model).
MAX_LIVE_ENVS = 2
SUPPORTED_SUITES = ("libero_spatial",)


def libero_home() -> str:
    """Where scripts/setup-libero.sh put assets, init states and config: `AEGIS_LIBERO_HOME`
    (a relative one from the working directory: robosuite joins a relative path to its own
    asset folder), or `<sys.prefix>/share/aegis/libero` (the running venv's)."""
    home = os.environ.get("AEGIS_LIBERO_HOME")
    return os.path.abspath(home) if home else os.path.join(sys.prefix, "share", "aegis", "libero")


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Send Python-level prints of LIBERO/robosuite to stderr and mute their warnings."""
    with contextlib.redirect_stdout(sys.stderr), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _missing(path: str, what: str) -> FileNotFoundError:
    return FileNotFoundError(
        f"LIBERO {what} not found: {path}; run scripts/setup-libero.sh <venv> "
        f"(it installs them under {libero_home()})"
    )


class _Libero:
    """The imported LIBERO, robosuite and MuJoCo modules (imported once per process)."""

    _loaded: _Libero | None = None

    def __init__(self) -> None:
        home = libero_home()
        config_dir = os.environ.setdefault("LIBERO_CONFIG_PATH", os.path.join(home, "config"))
        if not os.path.isfile(os.path.join(config_dir, "config.yaml")):
            # Without it hf-libero writes a default config (and may prompt on a terminal).
            raise _missing(os.path.join(config_dir, "config.yaml"), "config")
        self.assets = os.path.join(home, "assets")
        if not os.path.isdir(self.assets):
            raise _missing(self.assets, "assets")
        if "mujoco" in sys.modules and "MUJOCO_GL" not in os.environ:
            log.warning("mujoco was imported before LiberoEnv set MUJOCO_GL; rendering may fail")
        self.mujoco_gl = os.environ.setdefault("MUJOCO_GL", "egl")
        if self.mujoco_gl in ("egl", "osmesa"):
            os.environ.setdefault("PYOPENGL_PLATFORM", self.mujoco_gl)
        with _quiet():
            import libero.libero as libero_root
            import mujoco
            from libero.libero import benchmark
            from libero.libero.envs.env_wrapper import ControlEnv

            # get_assets_path() answers this first when the directory exists, so env
            # construction never looks in ~/.cache or on the Hugging Face Hub. The symlink
            # setup-libero.sh makes in site-packages points at the same directory.
            libero_root._assets_path_cache = self.assets
        self.mujoco = mujoco
        self.benchmark = benchmark
        self.ControlEnv = ControlEnv
        self.versions = {
            name: importlib.metadata.version(name) for name in ("hf-libero", "robosuite", "mujoco")
        }

    @classmethod
    def load(cls) -> _Libero:
        if cls._loaded is None:
            cls._loaded = cls()
        return cls._loaded


def _axis_angle(quat_xyzw: np.ndarray) -> np.ndarray:
    """xyzw quaternion to axis-angle, in float32, with LeRobot's (and robosuite's) convention:
    w clipped to [-1, 1], zeros when sin(angle / 2) <= 1e-10."""
    q = np.asarray(quat_xyzw, dtype=np.float32)
    w = np.clip(q[3], np.float32(-1), np.float32(1))
    den = np.sqrt(np.maximum(np.float32(1) - w * w, np.float32(0)))
    if not den > 1e-10:
        return np.zeros(3, dtype=np.float32)
    scale = (np.float32(2) * np.arccos(w)) / den
    return (q[:3] * scale).astype(np.float32)


class _TaskEnv:
    """One robosuite env for one task, with camera sensors that render only when asked."""

    def __init__(self, lib: _Libero, bddl: str, resolution: int) -> None:
        self.render_now = False
        self.renders = 0
        with _quiet():
            self.env = lib.ControlEnv(
                bddl_file_name=bddl,
                camera_names=[cam for _, cam in CAMERAS],
                camera_heights=resolution,
                camera_widths=resolution,
                has_renderer=False,
                has_offscreen_renderer=True,
                use_camera_obs=True,
                control_freq=20,
                hard_reset=True,
            )
        self.blank = np.zeros((resolution, resolution, 3), dtype=np.uint8)
        self.seed: int | None = None  # the seed of the last reset (the model it built)
        self._gate_cameras()

    @property
    def inner(self) -> Any:
        return self.env.env

    def _gated(self, real: Callable) -> Callable:
        def gated(obs_cache: dict) -> np.ndarray:
            if self.render_now:
                self.renders += 1
                return real(obs_cache)
            return self.blank

        gated.__modality__ = real.__modality__  # type: ignore[attr-defined]
        gated.__name__ = getattr(real, "__name__", "camera_rgb")
        return gated

    def _gate_cameras(self) -> None:
        """Make each camera's sensor render only while `render_now` is set.

        An observable keeps its sampling clock whatever its sensor returns, so the frames taken
        are the ones robosuite takes with the cameras always on (the tests check it). Every hard
        reset builds fresh sensors through `_create_camera_sensors`; this instance's copy of that
        method gates them too, so a reset renders nothing (robosuite would render each camera
        twice there, for frames that the init state and settle steps replace anyway).
        """
        inner = self.inner
        for _, cam in CAMERAS:
            observable = inner._observables[f"{cam}_image"]
            observable.set_sensor(self._gated(observable._sensor))  # probes it with {}: no render
        create = inner._create_camera_sensors

        def create_gated(*args: Any, **kwargs: Any) -> tuple[list, list]:
            sensors, names = create(*args, **kwargs)
            return [
                self._gated(s) if n.endswith("_image") else s
                for s, n in zip(sensors, names, strict=True)
            ], names

        inner._create_camera_sensors = create_gated

    def reset(self, seed: int) -> None:
        self.render_now = False
        self.env.seed(seed)
        self.env.reset()
        self.seed = seed
        for robot in self.inner.robots:
            robot.controller.use_delta = True  # LeRobot's control_mode "relative"

    def step(self, action: Any, render: bool) -> dict:
        self.render_now = render
        try:
            raw, _, _, _ = self.env.step(action)
        finally:
            self.render_now = False
        return raw

    def close(self) -> None:
        with _quiet(), contextlib.suppress(Exception):
            self.env.close()


def _image_observable(name: str) -> bool:
    return name.endswith("_image")


class LiberoEnv:
    """LIBERO tasks keyed by (task, seed), as the Rust runner drives them through the worker.

    `reset(task, seed)`: `np.random.seed(seed)` (robosuite's `env.seed`), a hard reset, the init
    state `seed % 50` of the task, then 10 no-op settle steps; returns the step-0 observation.
    `step(action)` executes one 7-D action in [-1, 1]. Images are rendered on steps where
    `step % render_every == 0` (always at step 0). At most `MAX_LIVE_ENVS` robosuite envs live
    at once (least recently used is closed).
    """

    def __init__(
        self, suite: str = "libero_spatial", resolution: int = 256, render_every: int = 1
    ) -> None:
        if suite not in SUPPORTED_SUITES:
            raise ValueError(f"suite {suite!r} is not supported; supported: {SUPPORTED_SUITES}")
        if not isinstance(resolution, int) or not 16 <= resolution <= 2048:
            raise ValueError(f"resolution must be an int in [16, 2048], got {resolution!r}")
        if not isinstance(render_every, int) or render_every < 1:
            raise ValueError(f"render_every must be an int >= 1, got {render_every!r}")
        self.suite_name = suite
        self.resolution = resolution
        self.render_every = render_every
        self.horizon = HORIZONS[suite]
        self._lib = _Libero.load()
        with _quiet():
            self._suite = self._lib.benchmark.get_benchmark_dict()[suite]()
        self._tasks = [self._suite.get_task(i) for i in range(self._suite.get_num_tasks())]
        self._init_states: dict[int, np.ndarray] = {}
        self._envs: OrderedDict[int, _TaskEnv] = OrderedDict()
        self._current: _TaskEnv | None = None
        self._task = -1
        self._seed = -1
        self._step = 0
        self._done = True
        self._init_dir = os.path.join(libero_home(), "init_states")

    # ------------------------------------------------------------------ interface

    def info(self) -> dict:
        return {
            "tasks": [
                {"name": t.name, "instruction": t.language, "horizon": self.horizon}
                for t in self._tasks
            ],
            "action_dim": ACTION_DIM,
            "state_fields": [{"name": n, "len": k} for n, k in STATE_FIELDS],
            "cameras": [name for name, _ in CAMERAS],
            "about": {
                "hf_libero": self._lib.versions["hf-libero"],
                "robosuite": self._lib.versions["robosuite"],
                "mujoco": self._lib.versions["mujoco"],
                "assets_manifest_sha256": _assets_manifest_sha256(),
                "mujoco_gl": self._lib.mujoco_gl,
                "suite": self.suite_name,
                "resolution": self.resolution,
                "render_every": self.render_every,
                "settle_steps": SETTLE_STEPS,
            },
        }

    def reset(self, task: int, seed: int) -> dict:
        task = self._check_task(task)
        seed = _check_seed(seed)
        states = self._task_init_states(task)
        env = self._activate(task)
        self._done = True
        with _quiet():
            env.reset(seed)
            env.env.set_init_state(states[seed % len(states)])
            for i in range(SETTLE_STEPS):
                raw = env.step(list(SETTLE_ACTION), render=i == SETTLE_STEPS - 1)
        self._task, self._seed, self._step, self._done = task, seed, 0, False
        return self._observation(raw, images=True)

    def step(self, action: np.ndarray) -> dict:
        if self._current is None or self._done:
            raise RuntimeError("step() needs a live episode: call reset() first (or after done)")
        action = _check_action(action)
        step = self._step + 1
        images = step % self.render_every == 0
        env = self._current
        with _quiet():
            raw = env.step(action, render=images)
            success = bool(env.env.check_success())
        self._step = step
        self._done = success or step >= self.horizon
        return {
            "observation": self._observation(raw, images=images),
            "success": success,
            "done": self._done,
            "failure_mode": "",
        }

    def snapshot(self) -> dict:
        """Everything a bit-exact `restore` needs (docs/libero.md, "Snapshot and restore")."""
        if self._current is None:
            raise RuntimeError("snapshot() needs a live episode: call reset() first")
        inner = self._current.inner
        mj = self._lib.mujoco
        model, data = inner.sim.model._model, inner.sim.data._data
        spec = mj.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mj.mj_stateSize(model, spec), dtype=np.float64)
        mj.mj_getState(model, data, physics, spec)
        robot = inner.robots[0]
        ctrl = robot.controller
        observables = {}
        for name, ob in inner._observables.items():
            entry: dict[str, Any] = {
                "time_since_last_sample": float(ob._time_since_last_sample),
                "sampled": bool(ob._sampled),
                "current_delay": float(ob._current_delay),
            }
            if not _image_observable(name):
                entry["value"] = np.array(ob._current_observed_value)
            observables[name] = entry
        cache = {k: np.array(v) for k, v in inner._obs_cache.items() if not _image_observable(k)}
        kind, keys, pos, has_gauss, gauss = np.random.get_state()
        return {
            "task": self._task,
            "seed": self._seed,
            "step": self._step,
            "done": self._done,
            "mj_state": physics,
            "gripper_current_action": np.array(robot.gripper.current_action, dtype=np.float64),
            "goal_pos": np.array(ctrl.goal_pos, dtype=np.float64),
            "goal_ori": np.array(ctrl.goal_ori, dtype=np.float64),
            "controller_new_update": bool(ctrl.new_update),
            "env_timestep": int(inner.timestep),
            "env_cur_time": float(inner.cur_time),
            "env_done": bool(inner.done),
            "observables": observables,
            "obs_cache": cache,
            "np_random": {
                "kind": str(kind),
                "keys": np.array(keys, dtype=np.uint32),
                "pos": int(pos),
                "has_gauss": int(has_gauss),
                "cached_gaussian": float(gauss),
            },
        }

    def restore(self, state: dict) -> None:
        try:
            task = self._check_task(state["task"])
            seed = _check_seed(state["seed"])
            physics = np.asarray(state["mj_state"], dtype=np.float64)
            observables = state["observables"]
            rng = state["np_random"]
        except KeyError as err:
            raise ValueError(f"restore(): the snapshot lacks {err}") from None
        env = self._activate(task)
        mj = self._lib.mujoco
        with _quiet():
            if env.seed != seed:
                env.reset(seed)  # rebuild this episode's model before loading its state
            inner = env.inner
            model, data = inner.sim.model._model, inner.sim.data._data
            spec = mj.mjtState.mjSTATE_INTEGRATION
            if physics.shape != (mj.mj_stateSize(model, spec),):
                raise ValueError(f"restore(): mj_state has shape {physics.shape}, not this model's")
            mj.mj_setState(model, data, physics, spec)
            inner.sim.forward()
            robot = inner.robots[0]
            ctrl = robot.controller
            ctrl.update(force=True)  # refresh ee pose, Jacobians and mass matrix from the state
            ctrl.new_update = bool(state["controller_new_update"])
            ctrl.goal_pos = np.array(state["goal_pos"], dtype=np.float64)
            ctrl.goal_ori = np.array(state["goal_ori"], dtype=np.float64)
            robot.gripper.current_action = np.array(
                state["gripper_current_action"], dtype=np.float64
            )
            inner.timestep = int(state["env_timestep"])
            inner.cur_time = float(state["env_cur_time"])
            inner.done = bool(state["env_done"])
            for name, ob in inner._observables.items():
                saved = observables[name]
                ob._time_since_last_sample = float(saved["time_since_last_sample"])
                ob._sampled = bool(saved["sampled"])
                ob._current_delay = float(saved["current_delay"])
                if "value" in saved:
                    value = np.array(saved["value"])
                    ob._current_observed_value = value.item() if value.ndim == 0 else value
            inner._obs_cache = {k: np.array(v) for k, v in state["obs_cache"].items()}
            np.random.set_state(
                (
                    str(rng["kind"]),
                    np.asarray(rng["keys"], dtype=np.uint32),
                    int(rng["pos"]),
                    int(rng["has_gauss"]),
                    float(rng["cached_gaussian"]),
                )
            )
        self._task, self._seed = task, seed
        self._step, self._done = int(state["step"]), bool(state["done"])

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
        self._current = None
        self._done = True

    # ------------------------------------------------------------------ internals

    @property
    def renders(self) -> int:
        """Camera frames rendered by the gated sensors so far (all live envs; for tests)."""
        return sum(env.renders for env in self._envs.values())

    def _check_task(self, task: Any) -> int:
        if isinstance(task, bool) or not isinstance(task, int | np.integer):
            raise ValueError(f"task must be an int, got {type(task).__name__}")
        if not 0 <= int(task) < len(self._tasks):
            raise ValueError(
                f"task {task} is out of range: {self.suite_name} has {len(self._tasks)}"
            )
        return int(task)

    def _task_init_states(self, task: int) -> np.ndarray:
        states = self._init_states.get(task)
        if states is None:
            path = os.path.join(self._init_dir, f"{self._tasks[task].name}.npy")
            if not os.path.isfile(path):
                raise _missing(path, "init states")
            states = np.load(path, allow_pickle=False)
            if states.dtype != np.float64 or states.ndim != 2 or len(states) == 0:
                raise ValueError(f"{path}: expected a 2-D float64 array, got {states.shape}")
            self._init_states[task] = states
        return states

    def _activate(self, task: int) -> _TaskEnv:
        env = self._envs.get(task)
        if env is None:
            while len(self._envs) >= MAX_LIVE_ENVS:
                _, old = self._envs.popitem(last=False)
                old.close()
            bddl = self._suite.get_task_bddl_file_path(task)
            log.info("building the robosuite env of task %d (%s)", task, self._tasks[task].name)
            env = _TaskEnv(self._lib, bddl, self.resolution)
            self._envs[task] = env
        self._envs.move_to_end(task)
        self._current = env
        return env

    def _observation(self, raw: dict, images: bool) -> dict:
        pos = np.asarray(raw["robot0_eef_pos"], dtype=np.float32)
        quat = np.asarray(raw["robot0_eef_quat"], dtype=np.float32)
        grip = np.asarray(raw["robot0_gripper_qpos"], dtype=np.float32)
        state = np.concatenate([pos, _axis_angle(quat), grip]).astype(np.float32)
        pictures = {}
        if images:
            for name, cam in CAMERAS:
                # robosuite's frames are OpenGL-convention (bottom row first); LeRobot rotates
                # them by 180 degrees (flips H and W): so do we.
                pictures[name] = np.ascontiguousarray(raw[f"{cam}_image"][::-1, ::-1])
        return {"state": state, "images": pictures, "step": self._step}


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an int, got {type(seed).__name__}")
    if not 0 <= int(seed) < 2**32:
        raise ValueError(f"seed {seed} is outside [0, 2**32) (np.random.seed's range)")
    return int(seed)


def _check_action(action: Any) -> np.ndarray:
    a = np.asarray(action)
    if a.shape != (ACTION_DIM,):
        raise ValueError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
    if not np.issubdtype(a.dtype, np.floating) and not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"action must be numeric, got dtype {a.dtype}")
    a = a.astype(np.float32, copy=False)
    for i, v in enumerate(a.tolist()):
        if not math.isfinite(v):
            raise ValueError(f"action[{i}] is {v}: actions must be finite")
    # Out-of-range entries go to robosuite as they are: its OSC controller clips its input to
    # [-1, 1] (Controller.scale_action) and the gripper reads only the sign, exactly as in
    # LeRobot's LIBERO evaluation, which does not clip either.
    return a


def _assets_manifest_sha256() -> str:
    """sha256 of the installed asset manifest copy (setup-libero.sh keeps it next to the assets)
    or, in a checkout, of scripts/libero-assets.sha256; "" if neither is found."""
    here = os.path.dirname(os.path.abspath(__file__))
    candidates = [
        os.path.join(libero_home(), "libero-assets.sha256"),
        os.path.join(here, "..", "..", "..", "scripts", "libero-assets.sha256"),
    ]
    for path in candidates:
        if os.path.isfile(path):
            with open(path, "rb") as f:
                return hashlib.sha256(f.read()).hexdigest()
    return ""


def _bench(argv: list[str] | None = None) -> None:
    """Timings for docs/libero.md; results go to stderr as JSON lines.

    python -m aegis_reflex.worker.libero_env --resolution 128 256 --steps 40
    """
    import argparse
    import json
    import time

    parser = argparse.ArgumentParser(description=_bench.__doc__)
    parser.add_argument("--resolution", type=int, nargs="+", default=[128, 256])
    parser.add_argument("--steps", type=int, default=40, help="steps per render_every setting")
    parser.add_argument("--task", type=int, default=0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    rng = np.random.default_rng(0)

    def emit(**fields: Any) -> None:
        print(json.dumps(fields), file=sys.stderr, flush=True)

    t = time.perf_counter()
    _Libero.load()
    emit(
        what="import", seconds=round(time.perf_counter() - t, 2), mujoco_gl=os.environ["MUJOCO_GL"]
    )
    for res in args.resolution:
        env = LiberoEnv(resolution=res)
        t = time.perf_counter()
        env._activate(args.task)
        emit(what="construct", resolution=res, seconds=round(time.perf_counter() - t, 2))
        for i in range(3):
            t = time.perf_counter()
            env.reset(args.task, i)
            emit(what="reset", resolution=res, seconds=round(time.perf_counter() - t, 2))
        for every in (1, 10, 10**9):
            env.render_every = every
            env.reset(args.task, 0)
            acts = rng.uniform(-1, 1, size=(args.steps, ACTION_DIM)).astype(np.float32)
            t = time.perf_counter()
            for a in acts:
                env.step(a)
            dt = time.perf_counter() - t
            emit(
                what="steps",
                resolution=res,
                render_every=every if every < 10**9 else "never",
                steps=args.steps,
                steps_per_s=round(args.steps / dt, 2),
            )
        t = time.perf_counter()
        for _ in range(10):
            snap = env.snapshot()
            env.restore(snap)
        emit(what="snapshot+restore", resolution=res, ms=round((time.perf_counter() - t) * 100, 2))
        env.close()


if __name__ == "__main__":
    _bench()
