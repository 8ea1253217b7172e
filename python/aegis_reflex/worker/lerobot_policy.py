"""A LeRobot policy (SmolVLA, π0.5, …) behind the worker protocol: one chunk per ``infer``.

The observation path is LeRobot's own LIBERO evaluation path (``lerobot-eval`` 0.7): the
simulator gives canonical observations (images HWC ``uint8`` already rotated by 180°, the 8-D
state), ``prepare_canonical_observation`` makes them float CHW tensors in [0, 1] with a batch
dimension, ``task`` is the instruction as a one-element list, and the policy's pre-processor
(loaded from the pretrained directory's ``policy_preprocessor.json`` when it has one) adds the
newline, tokenizes, moves to the device and normalises the state. The chunk comes from
``predict_action_chunk(batch, noise=…)`` and goes through the post-processor (unnormalising the
actions) before the first ``chunk_len`` actions are returned.

Nothing here writes to standard output: that stream carries the worker protocol.
"""

from __future__ import annotations

import contextlib
import difflib
import hashlib
import inspect
import logging
import os
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np

LOG = logging.getLogger(__name__)

# The worker's camera names, in the order of the policy's (non-empty) image features: LeRobot's
# LIBERO env maps agentview_image -> observation.images.image and robot0_eye_in_hand_image ->
# observation.images.image2.
CAMERAS = ("agentview", "eye_in_hand")
OBS_STATE = "observation.state"
OBS_IMAGES_PREFIX = "observation.images."
EMPTY_CAMERA_PREFIX = "observation.images.empty_camera_"
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
PREPROCESSOR_FILE = "policy_preprocessor.json"
POSTPROCESSOR_FILE = "policy_postprocessor.json"


def role_seed(role: str) -> int:
    """The torch seed for a role's random weights: the first 8 bytes of sha256(role), as u63."""
    digest = hashlib.sha256(role.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "little") & ((1 << 63) - 1)


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _torch_stack(torch: Any, device: str) -> dict[str, Any]:
    """torch's version and, on a GPU, the CUDA version and the device's name and
    memory: what a published number must be traceable to."""
    out: dict[str, Any] = {"torch": str(torch.__version__)}
    if device.startswith("cuda") and torch.cuda.is_available():
        props = torch.cuda.get_device_properties(torch.device(device))
        out.update(
            cuda=str(torch.version.cuda),
            device_name=str(props.name),
            device_memory_gib=round(props.total_memory / 2**30, 1),
        )
    elif device == "cpu":
        out["device_name"] = platform.processor() or platform.machine()
    return out


def _resolve_dir(path: str) -> Path:
    """A local directory as is; a hub id only from the local Hugging Face cache (no network)."""
    local = Path(path).expanduser()
    if local.is_dir():
        return local.resolve()
    from huggingface_hub import snapshot_download

    try:
        return Path(snapshot_download(repo_id=path, local_files_only=True))
    except Exception as e:  # the hub raises many kinds; all mean "not cached" here
        raise FileNotFoundError(
            f"policy path {path!r} is neither a local directory nor a hub id in the local "
            f"Hugging Face cache ({type(e).__name__}: {e})"
        ) from e


class LeRobotPolicy:
    """One LeRobot policy, its pre- and post-processors, and the tap for one layer's outputs."""

    def __init__(
        self,
        role: str,
        path: str,
        device: str = "cpu",
        random_weights: bool = False,
        n_action_steps: int = 0,
    ) -> None:
        # LeRobot prints progress ("Reducing the number of VLM layers ...") to standard output,
        # which carries the worker protocol: send it to standard error instead.
        with contextlib.redirect_stdout(sys.stderr):
            self._build(role, path, device, random_weights, n_action_steps)

    def _build(
        self, role: str, path: str, device: str, random_weights: bool, n_action_steps: int
    ) -> None:
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        import torch

        torch.set_num_threads(int(os.environ.get("AEGIS_TORCH_THREADS", "1")))

        import lerobot
        from lerobot.configs import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        self.role = role
        self.device = device
        self.random_weights = random_weights
        self._dir = _resolve_dir(path)
        self._lerobot_version = str(getattr(lerobot, "__version__", "unknown"))
        self._stack = _torch_stack(torch, device)

        config = PreTrainedConfig.from_pretrained(str(self._dir))
        config.device = device
        if n_action_steps < 0:
            raise ValueError(f"n_action_steps must be >= 0, got {n_action_steps}")
        chunk_size = int(getattr(config, "chunk_size", 0) or getattr(config, "horizon", 0) or 0)
        if n_action_steps > 0:
            if chunk_size and n_action_steps > chunk_size:
                raise ValueError(
                    f"n_action_steps {n_action_steps} exceeds the policy's chunk size {chunk_size}"
                )
            config.n_action_steps = n_action_steps
        self.config = config
        self.chunk_len = int(config.n_action_steps)
        self._chunk_size = chunk_size or self.chunk_len

        policy_cls = get_policy_class(config.type)
        if random_weights:
            config_bytes = (self._dir / CONFIG_FILE).read_bytes()
            self._weights_sha256 = "random:" + hashlib.sha256(config_bytes).hexdigest()
            torch.manual_seed(role_seed(role))
            policy = policy_cls(config)
            policy.to(device)
        else:
            policy = policy_cls.from_pretrained(str(self._dir), config=config)
            weights = self._dir / WEIGHTS_FILE
            if weights.is_file():
                self._weights_sha256 = _sha256_file(weights)
            else:  # sharded: hash the shards' hashes in name order
                shards = sorted(self._dir.glob("*.safetensors"))
                h = hashlib.sha256()
                for shard in shards:
                    h.update(_sha256_file(shard).encode())
                self._weights_sha256 = "shards:" + h.hexdigest()
        policy.eval()
        self.policy = policy

        if (self._dir / PREPROCESSOR_FILE).is_file() and (self._dir / POSTPROCESSOR_FILE).is_file():
            self.preprocessor, self.postprocessor = make_pre_post_processors(
                config,
                pretrained_path=str(self._dir),
                preprocessor_overrides={"device_processor": {"device": device}},
            )
        else:
            LOG.warning(
                "%s has no %s/%s: building %s's default processors without dataset statistics "
                "(state and actions pass through unnormalised)",
                self._dir,
                PREPROCESSOR_FILE,
                POSTPROCESSOR_FILE,
                config.type,
            )
            self.preprocessor, self.postprocessor = make_pre_post_processors(config)

        action_feature = config.action_feature
        if action_feature is None:
            raise ValueError(f"{self._dir}: the policy has no action output feature")
        self.action_dim = int(action_feature.shape[0])
        state_feature = config.input_features.get(OBS_STATE)
        self.state_dim = int(state_feature.shape[0]) if state_feature is not None else None
        image_keys = [k for k in config.image_features if not k.startswith(EMPTY_CAMERA_PREFIX)]
        if len(image_keys) > len(CAMERAS):
            raise ValueError(
                f"the policy wants {len(image_keys)} cameras ({image_keys}); the worker has "
                f"{len(CAMERAS)} ({list(CAMERAS)})"
            )
        if not image_keys:
            raise ValueError(f"{self._dir}: the policy has no image input feature")
        # The batch takes the keys before the pre-processor's rename step (lerobot-eval's
        # --rename_map, saved in policy_preprocessor.json): invert it for the policy's keys.
        renamed: dict[str, str] = {}
        for step in getattr(self.preprocessor, "steps", []):
            rename_map = getattr(step, "rename_map", None)
            if isinstance(rename_map, dict):
                renamed.update({new: old for old, new in rename_map.items()})
        self._state_key = renamed.get(OBS_STATE, OBS_STATE)
        # worker camera name -> the batch key that becomes the policy's image feature
        self.camera_keys: dict[str, str] = {
            camera: renamed.get(key, key) for camera, key in zip(CAMERAS, image_keys, strict=False)
        }

        accepts_noise = "noise" in inspect.signature(policy.predict_action_chunk).parameters
        max_action_dim = int(getattr(config, "max_action_dim", self.action_dim))
        self.noise_shape: list[int] | None = (
            [self._chunk_size, max_action_dim] if accepts_noise else None
        )
        self._modules = dict(policy.named_modules())
        self._modules.pop("", None)
        self._parameters = sum(p.numel() for p in policy.parameters())
        LOG.info(
            "%s policy %s (%s, %d parameters, %s) on %s, chunk_len %d",
            role,
            self._dir,
            config.type,
            self._parameters,
            "random weights" if random_weights else "pretrained",
            device,
            self.chunk_len,
        )

    def info(self) -> dict[str, Any]:
        return {
            "chunk_len": self.chunk_len,
            "action_dim": self.action_dim,
            "noise_shape": None if self.noise_shape is None else list(self.noise_shape),
            "layers": list(self._modules),
            "parameters": int(self._parameters),
            "weights_sha256": self._weights_sha256,
            "about": {
                "lerobot": self._lerobot_version,
                "policy_type": str(self.config.type),
                "device": self.device,
                **self._stack,
            },
        }

    def reset(self) -> None:
        self.policy.reset()
        self.preprocessor.reset()
        self.postprocessor.reset()

    # -- validation -----------------------------------------------------------------------

    def _state(self, observation: dict[str, Any]) -> np.ndarray:
        if "state" not in observation:
            raise ValueError("observation.state: missing")
        state = np.asarray(observation["state"])
        if state.dtype.kind not in "fiu" or state.ndim != 1:
            raise ValueError(
                f"observation.state: expected a 1-D float32 array, got {state.dtype} {state.shape}"
            )
        if self.state_dim is not None and state.shape[0] != self.state_dim:
            raise ValueError(
                f"observation.state: expected length {self.state_dim}, got {state.shape[0]}"
            )
        state = state.astype(np.float32)
        if not np.all(np.isfinite(state)):
            raise ValueError("observation.state: contains NaN or infinity")
        fields = observation.get("state_fields")
        if fields is not None:
            try:
                total = sum(int(f["len"]) for f in fields)
            except (TypeError, KeyError, ValueError) as e:
                raise ValueError(
                    f"observation.state_fields: expected [{{name, len}}...], got {fields!r}"
                ) from e
            if total != state.shape[0]:
                raise ValueError(
                    f"observation.state_fields: lengths sum to {total}, state has {state.shape[0]}"
                )
        return state

    def _images(self, observation: dict[str, Any]) -> dict[str, np.ndarray]:
        images = observation.get("images")
        if not isinstance(images, dict):
            raise ValueError("observation.images: missing or not a map of camera -> image")
        unknown = sorted(set(images) - set(CAMERAS))
        if unknown:
            raise ValueError(f"observation.images: unknown camera(s) {unknown}; known {CAMERAS}")
        out = {}
        for camera, key in self.camera_keys.items():
            if camera not in images:
                raise ValueError(f"observation.images.{camera}: missing (the policy's {key})")
            image = images[camera]
            if not isinstance(image, np.ndarray):
                raise ValueError(
                    f"observation.images.{camera}: expected a numpy array, "
                    f"got {type(image).__name__}"
                )
            if image.dtype != np.uint8:
                raise ValueError(f"observation.images.{camera}: expected uint8, got {image.dtype}")
            if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
                raise ValueError(
                    f"observation.images.{camera}: expected (H, W, 3), got {image.shape}"
                )
            out[key] = np.ascontiguousarray(image)
        return out

    def _noise(self, noise: np.ndarray | None) -> Any:
        if noise is None:
            return None
        import torch

        if self.noise_shape is None:
            raise ValueError("noise: this policy's predict_action_chunk takes no noise")
        arr = np.asarray(noise)
        if arr.dtype != np.float32:
            raise ValueError(f"noise: expected float32, got {arr.dtype}")
        if arr.ndim == 3 and arr.shape[0] == 1:
            arr = arr[0]
        if list(arr.shape) != self.noise_shape:
            raise ValueError(f"noise: expected shape {self.noise_shape}, got {list(arr.shape)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("noise: contains NaN or infinity")
        return torch.from_numpy(np.ascontiguousarray(arr)[None].copy()).to(self.device)

    def _tap_module(self, tap: str) -> Any:
        module = self._modules.get(tap)
        if module is None:
            close = difflib.get_close_matches(tap, list(self._modules), n=5, cutoff=0.6)
            raise ValueError(
                f"tap: no module named {tap!r} in the {self.config.type} policy; "
                f"close matches: {close if close else 'none'}"
            )
        return module

    # -- inference ------------------------------------------------------------------------

    def _canonical(self, observation: dict[str, Any]) -> tuple[dict[str, np.ndarray], str]:
        """One observation checked: its images and state by the policy's keys, its instruction."""
        if not isinstance(observation, dict):
            raise ValueError(f"observation: expected a map, got {type(observation).__name__}")
        state = self._state(observation)
        images = self._images(observation)
        instruction = observation.get("instruction")
        if not isinstance(instruction, str):
            raise ValueError(
                f"observation.instruction: expected a string, got {type(instruction).__name__}"
            )
        step = observation.get("step", 0)
        if isinstance(step, bool) or not isinstance(step, int | np.integer) or step < 0:
            raise ValueError(f"observation.step: expected an integer >= 0, got {step!r}")
        canonical = dict(images)
        canonical[self._state_key] = state
        return canonical, instruction

    def build_batch(self, observation: dict[str, Any]) -> dict[str, Any]:
        """The pre-processed batch for one observation, as lerobot-eval builds it."""
        return self._build_batch([observation])

    def _build_batch(self, observations: list[dict[str, Any]]) -> dict[str, Any]:
        """The pre-processed batch of several observations, stacked on the batch dimension as
        lerobot-eval stacks a vector env's."""
        from lerobot.envs.utils import prepare_canonical_observation

        parts = [self._canonical(o) for o in observations]
        keys = list(parts[0][0])
        for i, (canonical, _) in enumerate(parts):
            for key in keys:
                if canonical[key].shape != parts[0][0][key].shape:
                    raise ValueError(
                        f"items[{i}].observation: {key} has shape {canonical[key].shape}, "
                        f"item 0's has {parts[0][0][key].shape}; a batch needs one shape"
                    )
        stacked = {key: np.stack([c[key] for c, _ in parts]) for key in keys}
        batch = prepare_canonical_observation(stacked)
        batch["task"] = [instruction for _, instruction in parts]
        return self.preprocessor(batch)

    def infer_batch(self, items: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """One chunk per item (``{"observation", "noise", "tap"}``) in one forward pass.

        The observations are stacked on the batch dimension; each item keeps its own noise
        and gets its own captures (its row of the tapped layer's output). Either every item
        brings noise or none does, and the tapped items name one layer. A chunk may differ
        from the same item's one-at-a-time :meth:`infer` by float rounding (docs/libero.md,
        "Batched policy calls")."""
        with contextlib.redirect_stdout(sys.stderr):
            return self._infer_batch(items)

    def _infer_batch(self, items: list[dict[str, Any]]) -> list[dict[str, Any]]:
        import torch

        if not isinstance(items, list) or not items:
            raise ValueError("items: expected a non-empty list of {observation, noise, tap}")
        for i, item in enumerate(items):
            if not isinstance(item, dict) or "observation" not in item:
                raise ValueError(f"items[{i}]: expected a map with an observation")
        taps = {item["tap"] for item in items if item.get("tap") is not None}
        if len(taps) > 1:
            raise ValueError(f"items: one tapped layer per batch, got {sorted(taps)}")
        tap = next(iter(taps), None)
        with_noise = [item.get("noise") is not None for item in items]
        if any(with_noise) and not all(with_noise):
            raise ValueError(
                "items: every item brings noise or none does; "
                f"items {[i for i, n in enumerate(with_noise) if not n]} have none"
            )
        noise_t = None
        if all(with_noise):
            noise_t = torch.cat([self._noise(item["noise"]) for item in items])
        module = self._tap_module(tap) if tap is not None else None
        batch = self._build_batch([item["observation"] for item in items])
        actions_np, captures = self._forward(batch, noise_t, module)
        if module is not None and not captures:
            raise RuntimeError(f"tap: the hook on {tap!r} never fired during the chunk prediction")
        n = len(items)
        if actions_np.ndim == 2 and n == 1:
            actions_np = actions_np[None]
        if actions_np.ndim != 3 or actions_np.shape[0] != n:
            raise RuntimeError(f"policy returned actions of shape {actions_np.shape} for {n} items")
        out = []
        for i, item in enumerate(items):
            rows = [c[i] for c in captures] if item.get("tap") is not None else []
            out.append({"actions": self._chunk(actions_np[i]), "captures": self._rows(rows, tap)})
        return out

    def _forward(self, batch: dict[str, Any], noise_t: Any, module: Any) -> tuple[Any, list[Any]]:
        """The chunk prediction on a batch, with the tapped module's output per denoising step
        (``[batch, positions, d]`` each)."""
        import torch

        captures: list[np.ndarray] = []

        def hook(_module: Any, _inputs: Any, output: Any) -> None:
            out = output[0] if isinstance(output, tuple) else output
            captures.append(out.detach().to("cpu", torch.float32).numpy().copy())

        handle = module.register_forward_hook(hook) if module is not None else None
        try:
            with torch.inference_mode():
                if noise_t is None:
                    chunk = self.policy.predict_action_chunk(batch)
                else:
                    chunk = self.policy.predict_action_chunk(batch, noise=noise_t)
                actions = self.postprocessor(chunk)
        finally:
            if handle is not None:
                handle.remove()
        return actions.detach().to("cpu", torch.float32).numpy(), captures

    def _chunk(self, actions_np: np.ndarray) -> np.ndarray:
        """One item's actions, checked against the policy's chunk length and action length."""
        if actions_np.ndim != 2 or actions_np.shape[1] != self.action_dim:
            raise RuntimeError(f"policy returned actions of shape {actions_np.shape}")
        if actions_np.shape[0] < self.chunk_len:
            raise RuntimeError(
                f"policy returned {actions_np.shape[0]} actions, fewer than chunk_len "
                f"{self.chunk_len}"
            )
        return np.ascontiguousarray(actions_np[: self.chunk_len], dtype=np.float32)

    @staticmethod
    def _rows(captures: list[np.ndarray], tap: str | None) -> list[np.ndarray]:
        for c in captures:
            if c.ndim != 2:
                raise RuntimeError(f"tap: {tap!r} produced {c.shape}, expected [positions, d]")
        return captures

    def infer(
        self, observation: dict[str, Any], noise: np.ndarray | None, tap: str | None
    ) -> dict[str, Any]:
        """One chunk: ``{"actions": [chunk_len, action_dim] float32, "captures": [...]}``."""
        with contextlib.redirect_stdout(sys.stderr):
            return self._infer(observation, noise, tap)

    def _infer(
        self, observation: dict[str, Any], noise: np.ndarray | None, tap: str | None
    ) -> dict[str, Any]:
        module = self._tap_module(tap) if tap is not None else None
        noise_t = self._noise(noise)
        batch = self.build_batch(observation)
        actions_np, captures = self._forward(batch, noise_t, module)
        if module is not None and not captures:
            raise RuntimeError(f"tap: the hook on {tap!r} never fired during the chunk prediction")
        if actions_np.ndim == 3:
            actions_np = actions_np[0]
        return {
            "actions": self._chunk(actions_np),
            "captures": self._rows([c[0] for c in captures], tap),
        }


__all__ = ["CAMERAS", "LeRobotPolicy", "role_seed"]
