#!/usr/bin/env bash
# The screenshot of docs/VIEWER.md: 5 s of a synthetic camera through the service, logged by
# `kinehand watch --rerun --save`, rendered by the pinned Rerun viewer under Xvfb (Mesa's
# software Vulkan; as root it installs Debian's xvfb and mesa-vulkan-drivers when missing)
# with the viewer's own --screenshot-to.
#   scripts/viewer_screenshot.sh [OUT.png]      (default docs/viewer.png)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
source scripts/viewer_deps.sh
out=${1:-docs/viewer.png}
if ! command -v Xvfb > /dev/null || [ ! -e /usr/share/vulkan/icd.d/lvp_icd.x86_64.json ]; then
  [ "$(id -u)" = 0 ] || { echo "needs xvfb and mesa-vulkan-drivers (apt-get install xvfb mesa-vulkan-drivers)" >&2; exit 1; }
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends xvfb mesa-vulkan-drivers > /dev/null
fi
# The test profile: what scripts/test.sh builds already (the rerun SDK is a long build).
cargo build --profile test --locked -p kinehand --features rerun
bin=target/debug/kinehand
work=$(mktemp -d)
prefix=kinehand-screenshot-$$
pids=()
cleanup() { kill "${pids[@]}" 2> /dev/null || true; wait 2> /dev/null || true; rm -rf "$work"; }
trap cleanup EXIT
(exec -a kinehand-service "$bin" --model-dir models/default --prefix "$prefix" > "$work/service.log" 2>&1) &
pids+=($!)
timeout 120 bash -c "until grep -q ready '$work/service.log'; do sleep 0.2; done"
"$bin" watch --prefix "$prefix" --rerun --save "$work/view.rrd" --seconds 7 > "$work/watch.log" &
watch=$!
timeout 60 bash -c "until grep -q 'watching prefix' '$work/watch.log'; do sleep 0.2; done"
"$bin" camera synth --prefix "$prefix" --rate 30 --seconds 5 --background > /dev/null
wait "$watch"
tail -3 "$work/watch.log"
Xvfb :77 -screen 0 1600x1000x24 > /dev/null 2>&1 &
pids+=($!)
sleep 1
# The pointer off the views (a tooltip would cover one), where xdotool is there.
if command -v xdotool > /dev/null; then DISPLAY=:77 xdotool mousemove 1599 999 || true; fi
DISPLAY=:77 XDG_RUNTIME_DIR=$work timeout 120 rerun --window-size 1600x1000 \
  --screenshot-to "$out" "$work/view.rrd" > "$work/viewer.log" 2>&1 || true
[ -s "$out" ] || { cat "$work/viewer.log" >&2; echo "no screenshot" >&2; exit 1; }
# The viewer renders at twice the window size; half of it is plenty for the docs.
"$KINEHAND_VIEWER_PYTHON" -c "import sys; from PIL import Image; i = Image.open(sys.argv[1]); i.resize((i.width // 2, i.height // 2), Image.LANCZOS).save(sys.argv[1], optimize=True)" "$out"
echo "screenshot: $out"
