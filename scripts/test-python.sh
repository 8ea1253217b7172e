#!/usr/bin/env bash
# The Python package's tests: builds the wheel with maturin, installs it into a
# fresh virtual environment (target/py-test, recreated every run) with the test
# requirements, and runs pytest there against the release `aegis` binary, so
# that the tests see the installed package, not the source tree.
#
#   scripts/test-python.sh [PYTEST ARGS...]
#
# Needs scripts/setup-python.sh (run here unless AEGIS_PYTHON_READY=1 says it
# just ran) and the release `aegis` (cargo build --release; under
# $CARGO_TARGET_DIR when that is set).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv"
if [[ "${AEGIS_PYTHON_READY:-0}" != 1 ]]; then
    "$root/scripts/setup-python.sh"
fi
cargo_target="${CARGO_TARGET_DIR:-$root/target}"
if [[ ! -x "$cargo_target/release/aegis" ]]; then
    echo "test-python: building $cargo_target/release/aegis"
    cargo build --release --manifest-path "$root/Cargo.toml" --bin aegis
fi
wheels="$root/target/wheels"
if [[ "${AEGIS_REUSE_WHEEL:-0}" != 1 || -z "$(ls "$wheels"/aegis_reflex-*.whl 2>/dev/null)" ]]; then
    rm -rf "$wheels"
    (cd "$root/python" && "$venv/bin/maturin" build --profile wheel --quiet -o "$wheels")
fi
wheel="$(ls "$wheels"/aegis_reflex-*.whl)"
echo "test-python: testing $(basename "$wheel")"
fresh="$root/target/py-test"
rm -rf "$fresh"
"$venv/bin/uv" venv --quiet --python "$venv/bin/python" "$fresh"
"$venv/bin/uv" pip install --quiet --python "$fresh/bin/python" "$wheel" \
    -r "$root/python/requirements-dev.txt"
# openpi's client, for tests/test_serve.py: without its dependencies, whose pins are older than
# ours (its modules need only numpy, msgpack and websockets).
"$venv/bin/uv" pip install --quiet --python "$fresh/bin/python" --no-deps openpi-client==0.1.2
# The LeRobot policy plugin (tests/test_lerobot_plugin.py): LeRobot imports a distribution
# whose name starts with lerobot_policy_; its dependencies are installed above.
"$venv/bin/uv" pip install --quiet --python "$fresh/bin/python" --no-deps \
    "$root/python/plugins/lerobot_policy_aegis_gated"
echo "test-python: installed it into a fresh $fresh"
# From outside the source tree, so that `import aegis_reflex` is the installed wheel.
cd "$fresh"
# LIBERO's verified assets and init states are those setup-libero.sh put into .venv.
AEGIS_LIBERO_HOME="$venv/share/aegis/libero" HF_HUB_OFFLINE=1 \
AEGIS_BIN="$cargo_target/release/aegis" "$fresh/bin/python" -m pytest -p no:cacheprovider \
    "$root/python/tests" "$@"
