#!/usr/bin/env bash
# Screenshots of cfclient (the official Crazyflie client) flying a `crazyflock sitl` drone.
#
#   tools/cfclient_screenshots.sh [out_dir]      # default docs/img
#
# Needs: `.venv/bin/pip install cfclient` (not a crazyflock dependency), Xvfb and ImageMagick
# (`apt-get install -y xvfb imagemagick`). Starts Xvfb on :99 and `crazyflock sitl --n 1`, runs
# tools/cfclient_screenshots.py (cfclient's own main window, driven through its widgets), then
# shrinks each PNG to a 64-colour palette so it stays well under 300 KB.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-docs/img}
DISP=${DISPLAY_NUM:-99}
CFG=$(mktemp -d)                       # a fresh cfclient config (no settings from this machine)
Xvfb ":$DISP" -screen 0 1600x900x24 -nolisten tcp >/dev/null 2>&1 &
XPID=$!
.venv/bin/crazyflock sitl --n 1 --port 19850 >"$CFG/sitl.log" 2>&1 &
SPID=$!
cleanup() { kill "$SPID" "$XPID" 2>/dev/null || true; wait "$SPID" "$XPID" 2>/dev/null || true; rm -rf "$CFG"; }
trap cleanup EXIT
sleep 3
rc=0
DISPLAY=":$DISP" XDG_CONFIG_HOME="$CFG" HOME="$CFG" QT_QPA_PLATFORM=xcb \
  timeout 240 .venv/bin/python tools/cfclient_screenshots.py --uri udp://127.0.0.1:19850 --out "$OUT" "${@:2}" \
  || rc=$?
for f in "$OUT"/cfclient_*.png; do
  [ -e "$f" ] || continue
  convert "$f" -colors 64 -strip PNG8:"$f"
  echo "$f: $(du -k "$f" | cut -f1) KB"
done
exit $rc
