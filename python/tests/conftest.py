"""Shared fixtures: the repository's examples and the ``aegis`` binary to compare with."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
FIXTURES = ROOT / "docs" / "fixtures"


@pytest.fixture(scope="session")
def aegis_bin() -> Path:
    """The command line built from the same checkout (``AEGIS_BIN`` overrides)."""
    path = Path(os.environ.get("AEGIS_BIN", ROOT / "target" / "release" / "aegis"))
    if not path.exists():
        pytest.fail(f"{path} is missing: build it with cargo build --release (or set AEGIS_BIN)")
    return path


@pytest.fixture(scope="session")
def cli(aegis_bin: Path):
    """Runs ``aegis ARGS...`` and fails the test unless it exits with ``status``."""

    def run(*args: object, status: int = 0) -> subprocess.CompletedProcess[str]:
        done = subprocess.run(
            [str(aegis_bin), *map(str, args)], capture_output=True, text=True, check=False
        )
        assert done.returncode == status, f"aegis {' '.join(map(str, args))}: {done.stderr}"
        return done

    return run


@pytest.fixture(scope="session")
def tiny_module() -> Any:
    """``fixtures/tiny_smolvla.py`` as a module: the tiny SmolVLA's maker, its tap, and a probe
    and thresholds for it (``tiny_probe``, ``constant_thresholds``)."""
    import importlib.util

    path = Path(__file__).resolve().parent / "fixtures" / "tiny_smolvla.py"
    spec = importlib.util.spec_from_file_location("tiny_smolvla", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def tiny_smolvla(tiny_module: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny random-weight SmolVLA's pretrained directory (``fixtures/tiny_smolvla.py``),
    written once per session for every test that loads one; tests only read it."""
    return Path(tiny_module.make_tiny_smolvla(tmp_path_factory.mktemp("tiny_smolvla")))
