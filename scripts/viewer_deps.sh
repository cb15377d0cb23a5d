# Sourced by scripts/test.sh (and by hand before `kinehand watch --rerun`): the Rerun viewer
# of the `rerun` feature, PyPI's rerun-sdk pinned to the version the kinehand build logs with
# (cli/Cargo.toml), in its own venv (.venv-viewer, about 740 MB) so that its numpy and pyarrow
# never touch the training venv. Sets KINEHAND_VIEWER_PYTHON and puts the `rerun` program on
# PATH. The viewer's usage analytics are switched off at install (`rerun analytics disable`);
# kinehand's own build of the SDK has none (no `analytics` feature).
_viewer=${KINEHAND_ROOT:?source scripts/env.sh first}/.venv-viewer
_pin=rerun-sdk==0.36.3
if [ "$(cat "$_viewer/.kinehand-pin" 2> /dev/null)" != "$_pin" ]; then
  echo "setup: installing $_pin into .venv-viewer" >&2
  python3 -m venv "$_viewer"
  "$_viewer/bin/python" -m pip install -q --disable-pip-version-check "$_pin"
  "$_viewer/bin/rerun" analytics disable > /dev/null 2>&1 || true
  echo "$_pin" > "$_viewer/.kinehand-pin"
fi
export KINEHAND_VIEWER_PYTHON=$_viewer/bin/python
export PATH=$PATH:$_viewer/bin
unset _viewer _pin
