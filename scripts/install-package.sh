#!/usr/bin/env bash
# Builds the Python package's wheel (maturin, release) into target/wheels and
# installs it into the project's environment (.venv), where the runner's
# Python workers (`python -m aegis_reflex.worker`) import it.
#
#   scripts/install-package.sh        # prints the wheel it installed
#
# Needs scripts/setup-python.sh first. The wheel build reuses the workspace's
# release build, so after `cargo build --release` it takes seconds.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv"
if [[ ! -x "$venv/bin/maturin" ]]; then
    echo "install-package: $venv has no maturin; run scripts/setup-python.sh first" >&2
    exit 1
fi
wheels="$root/target/wheels"
rm -rf "$wheels"
(cd "$root/python" && "$venv/bin/maturin" build --release --quiet -o "$wheels")
wheel="$(ls "$wheels"/aegis_reflex-*.whl)"
"$venv/bin/uv" pip install --quiet --python "$venv/bin/python" --reinstall-package aegis-reflex "$wheel"
echo "install-package: installed $(basename "$wheel") into $venv"
