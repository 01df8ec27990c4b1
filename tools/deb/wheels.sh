#!/usr/bin/env bash
# The package's PyPI modules (tools/deb/pydeps.py requirements) and what they need, as binary wheels for this
# machine's Python and architecture, into DIR with the requirements file: for the offline install into the venv,
#   /opt/gatewayd/venv/bin/pip install --no-index --find-links DIR -r /usr/share/gatewayd/requirements-pypi.txt
# (the throwaway-root test, or a board without internet). More arguments go to `pip download`, e.g. for an arm64
# board: --platform manylinux2014_aarch64 --python-version 3.11 --implementation cp.
set -euo pipefail
src=$(cd "$(dirname "$0")/../.." && pwd)
dir=${1:?usage: tools/deb/wheels.sh DIR [pip download arguments]}
shift
pip=${PIP:-$src/.venv/bin/pip}
mkdir -p "$dir"
python3 "$src/tools/deb/pydeps.py" requirements > "$dir/requirements-pypi.txt"
"$pip" download -q --only-binary=:all: -d "$dir" -r "$dir/requirements-pypi.txt" "$@"
echo "tools/deb/wheels.sh: $(find "$dir" -name '*.whl' | wc -l) wheels in $dir"
