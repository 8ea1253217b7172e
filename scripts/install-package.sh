#!/usr/bin/env bash
# Builds the Python package's wheel (maturin, Cargo.toml's `wheel` profile) into target/wheels and
# installs it into the project's environment (.venv), where the runner's
# Python workers (`python -m aegis_reflex.worker`) import it.
#
#   scripts/install-package.sh        # prints the wheel it installed
#
# Needs scripts/setup-python.sh first. The wheel has its own profile and links
# only the gate, the formats, the probe fit, the analysis and the report, so its
# first build compiles those and their dependencies (minutes, docs/ci.md); later
# builds reuse them.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv"
if [[ ! -x "$venv/bin/maturin" ]]; then
    echo "install-package: $venv has no maturin; run scripts/setup-python.sh first" >&2
    exit 1
fi
wheels="$root/target/wheels"
rm -rf "$wheels"
(cd "$root/python" && "$venv/bin/maturin" build --profile wheel --quiet -o "$wheels")
wheel="$(ls "$wheels"/aegis_reflex-*.whl)"
"$venv/bin/uv" pip install --quiet --python "$venv/bin/python" --reinstall-package aegis-reflex "$wheel"
echo "install-package: installed $(basename "$wheel") into $venv"
