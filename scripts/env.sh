# Sourced by the other scripts: makes sure the project-local venv exists with the pinned
# packages (quick when it does) and puts it first on PATH for torch-sys and the tests.
# Usage: source scripts/env.sh
KINEHAND_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export KINEHAND_ROOT
_venv=$KINEHAND_ROOT/.venv
_req=$KINEHAND_ROOT/training/requirements.txt
_stamp=$_venv/.kinehand-requirements
if [ ! -x "$_venv/bin/python" ]; then
  echo "setup: creating $_venv" >&2
  python3 -m venv "$_venv"
fi
if ! cmp -s "$_req" "$_stamp"; then
  echo "setup: installing training/requirements.txt into .venv (torch is about 4.7 GB)" >&2
  "$_venv/bin/python" -m pip install -q --disable-pip-version-check -r "$_req"
  cp "$_req" "$_stamp"
fi
export VIRTUAL_ENV=$_venv
export PATH=$_venv/bin:$PATH
export LIBTORCH_USE_PYTORCH=1
export KINEHAND_DATA=${KINEHAND_DATA:-$KINEHAND_ROOT/../shared/data}
unset _venv _req _stamp
