#!/usr/bin/env bash
# Creates the project's Python environment in .venv (Python >= 3.12: lerobot
# needs it) with the tools and libraries of python/requirements-dev.txt:
# maturin, pytest, ruff, numpy, pandas, safetensors, torch, lerobot with SmolVLA,
# hf-libero (LIBERO-Spatial in MuJoCo) and msgpack for the runner's workers;
# then LIBERO's assets and init states, each checked against the SHA-256
# manifests in scripts/ (scripts/setup-libero.sh).
#
#   scripts/setup-python.sh            # create or bring up to date; prints what it did
#   AEGIS_PYTHON=/path/to/python3.12 scripts/setup-python.sh
#
# Idempotent: when .venv already holds exactly these requirements (a stamp
# records their hash) it does nothing. Installs go through uv, whose cache makes
# the fresh test environment of scripts/test-python.sh cheap.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv"
req="$root/python/requirements-dev.txt"

find_python() {
    if [[ -n "${AEGIS_PYTHON:-}" ]]; then echo "$AEGIS_PYTHON"; return; fi
    # A pyenv shim answers `command -v` for versions it cannot run: try each.
    for candidate in python3.13 python3.12; do
        if "$candidate" -c 'pass' >/dev/null 2>&1; then
            "$candidate" -c 'import sys; print(sys.executable)'
            return
        fi
    done
    local pyenv_root="${PYENV_ROOT:-$HOME/.pyenv}"
    for candidate in "$pyenv_root"/versions/3.12.*/bin/python3.12 "$pyenv_root"/versions/3.13.*/bin/python3.13; do
        if [[ -x "$candidate" ]]; then echo "$candidate"; return; fi
    done
    echo "setup-python: no Python >= 3.12 found (lerobot needs it); install one or set AEGIS_PYTHON" >&2
    exit 1
}

stamp="$venv/.aegis-requirements.sha256"
want="$(sha256sum "$req" | cut -d' ' -f1)"
if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
    echo "setup-python: $venv is up to date ($("$venv/bin/python" --version), requirements $want)"
    # LIBERO's verified assets and init states (its own stamp; idempotent).
    "$root/scripts/setup-libero.sh" "$venv"
    exit 0
fi

python="$(find_python)"
version="$("$python" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 12))'; then
    echo "setup-python: $python is Python $version; lerobot needs >= 3.12 (set AEGIS_PYTHON)" >&2
    exit 1
fi
if [[ ! -x "$venv/bin/python" ]]; then
    "$python" -m venv "$venv"
    echo "setup-python: created $venv with $python (Python $version)"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check uv==0.13.15
"$venv/bin/uv" pip install --quiet --python "$venv/bin/python" -r "$req"
# openpi's client package, for its msgpack_numpy in the openpi client's test server. Without its
# dependencies: it pins numpy < 2, which it does not need (it uses only ndarray and dtype).
"$venv/bin/uv" pip install --quiet --python "$venv/bin/python" --no-deps openpi-client==0.1.2
echo "$want" > "$stamp"
echo "setup-python: installed python/requirements-dev.txt into $venv:"
"$venv/bin/uv" pip list --python "$venv/bin/python" 2>/dev/null \
    | grep -iE '^(maturin|numpy|pandas|pytest|ruff|safetensors|torch|lerobot|transformers|hf-libero|robosuite|mujoco|msgpack) ' | sed 's/^/  /'
# LIBERO's verified assets and init states (its own stamp; idempotent).
"$root/scripts/setup-libero.sh" "$venv"
