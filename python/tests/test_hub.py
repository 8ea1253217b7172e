"""``python -m aegis_reflex.hub check``: every file a configuration's policies load, named
before any episode runs, read from a Hugging Face cache laid out as the hub writes it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("huggingface_hub")


def cached_repo(cache: Path, repo: str, files: dict[str, str]) -> None:
    """``repo`` in the hub cache's layout: ``models--org--name/snapshots/REV/FILE`` and
    ``refs/main`` naming the revision."""
    base = cache / ("models--" + repo.replace("/", "--"))
    snapshot = base / "snapshots" / "0123456789abcdef0123456789abcdef01234567"
    snapshot.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (snapshot / name).write_text(text)
    (base / "refs").mkdir(exist_ok=True)
    (base / "refs" / "main").write_text(snapshot.name)


def check(config: Path, cache: Path) -> tuple[int, dict, str]:
    env = {**os.environ, "HF_HUB_CACHE": str(cache), "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "aegis_reflex.hub", "check", "--config", str(config), "--json"],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    return done.returncode, json.loads(done.stdout), done.stderr


def missing(doc: dict) -> list[tuple[str, str, str]]:
    return [
        (s["role"], s["source"], label)
        for s in doc["sources"]
        for label, path in s["files"].items()
        if path is None
    ]


def test_the_check_names_each_missing_file_of_each_role(tmp_path: Path) -> None:
    cache = tmp_path / "hub"
    config = tmp_path / "paper.toml"
    config.write_text(
        """
[policies.weak]
backend = "lerobot"
path = "lerobot/smolvla_libero"
[policies.strong]
backend = "lerobot"
path = "lerobot/pi05_libero"
[policies.second_strong]
backend = "lerobot"
path = "%s"
"""
        % (tmp_path / "checkpoints" / "groot")
    )
    # Nothing cached: each policy's own files are named; their dependencies cannot be
    # known until their config.json is there.
    code, doc, _ = check(config, cache)
    assert code == 1 and not doc["ok"]
    assert ("weak", "lerobot/smolvla_libero", "config.json") in missing(doc)
    assert (
        "strong",
        "lerobot/pi05_libero",
        "model.safetensors or model.safetensors.index.json",
    ) in missing(doc)
    assert ("second_strong", str(tmp_path / "checkpoints" / "groot"), "config.json") in missing(doc)

    # The policies are cached: now SmolVLA's VLM backbone and π0.5's tokenizer are needed.
    cached_repo(
        cache,
        "lerobot/smolvla_libero",
        {
            "config.json": json.dumps(
                {"type": "smolvla", "vlm_model_name": "HuggingFaceTB/SmolVLM2-500M-Video-Instruct"}
            ),
            "model.safetensors": "w",
        },
    )
    pre = {
        "steps": [
            {
                "registry_name": "tokenizer_processor",
                "config": {"tokenizer_name": "google/paligemma-3b-pt-224"},
            }
        ]
    }
    cached_repo(
        cache,
        "lerobot/pi05_libero",
        {
            "config.json": json.dumps({"type": "pi05"}),
            "model.safetensors": "w",
            "policy_preprocessor.json": json.dumps(pre),
        },
    )
    groot = tmp_path / "checkpoints" / "groot"
    groot.mkdir(parents=True)
    (groot / "config.json").write_text(json.dumps({"type": "groot"}))
    (groot / "model.safetensors").write_text("w")
    code, doc, _ = check(config, cache)
    assert code == 1
    assert sorted(missing(doc)) == sorted(
        [
            ("weak", "HuggingFaceTB/SmolVLM2-500M-Video-Instruct", "config.json"),
            (
                "weak",
                "HuggingFaceTB/SmolVLM2-500M-Video-Instruct",
                "tokenizer.json or tokenizer.model",
            ),
            ("weak", "HuggingFaceTB/SmolVLM2-500M-Video-Instruct", "tokenizer_config.json"),
            (
                "weak",
                "HuggingFaceTB/SmolVLM2-500M-Video-Instruct",
                "processor_config.json or preprocessor_config.json",
            ),
            ("strong", "google/paligemma-3b-pt-224", "tokenizer.json or tokenizer.model"),
            ("strong", "google/paligemma-3b-pt-224", "tokenizer_config.json"),
        ]
    )

    cached_repo(
        cache,
        "HuggingFaceTB/SmolVLM2-500M-Video-Instruct",
        {
            n: "{}"
            for n in [
                "config.json",
                "tokenizer.json",
                "tokenizer_config.json",
                "processor_config.json",
            ]
        },
    )
    cached_repo(
        cache, "google/paligemma-3b-pt-224", {"tokenizer.model": "m", "tokenizer_config.json": "{}"}
    )
    code, doc, stderr = check(config, cache)
    assert code == 0 and doc["ok"], stderr
    assert missing(doc) == []


def test_the_plain_check_prints_one_line_per_file_and_says_how_to_fetch(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text('[policies.weak]\nbackend = "lerobot"\npath = "org/nothing-here"\n')
    cache = str(tmp_path / "hub")

    def plain_check() -> subprocess.CompletedProcess[str]:
        env = {**os.environ, "HF_HUB_CACHE": cache, "HF_HUB_OFFLINE": "1"}
        command = [sys.executable, "-m", "aegis_reflex.hub", "check", "--config", str(config)]
        return subprocess.run(command, capture_output=True, text=True, env=env, check=False)

    done = plain_check()
    assert done.returncode == 1
    assert "MISSING weak          policy: org/nothing-here: config.json" in done.stdout
    assert "aegis_reflex.hub fetch" in done.stderr
    # An embedded configuration needs nothing.
    config.write_text("[grid]\nseeds = 2\n")
    done = plain_check()
    assert done.returncode == 0 and "nothing to fetch" in done.stderr
