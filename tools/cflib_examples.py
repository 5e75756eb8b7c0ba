"""Run cflib's own example scripts, unmodified, against the twin over UDP (as `crazyflock sitl`).

    .venv/bin/python tools/cflib_examples.py [--examples DIR] [--only NAME,...] [--timeout 90]

DIR defaults to the `examples/` folder that the installed cflib wheel ships into site-packages.
This process serves the drones exactly as `crazyflock sitl` does (MockRadio + SitlServer on
udp://127.0.0.1:19850+i), so that it can also record their ground truth. Each example runs in its
own subprocess, in a scratch directory (they write ./cache), with only its URI changed, through
the CFLIB_URI environment variable cflib's uri_helper reads. A script that takes its URIs from
neither (a hard-coded list) or waits for keyboard input is reported as not runnable unmodified and
is not started. Per script it prints: exit status, wall time, what the drone did (highest point,
horizontal path length, where it ended, armed / crashed / locked at the end) and the last line
the script printed.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crazyflock.radio import MockRadio  # noqa: E402
from crazyflock.radio.udp import SitlServer  # noqa: E402

PORT = 19850


def default_examples() -> Path:
    import cflib
    return Path(cflib.__file__).resolve().parents[1] / "examples"


def why_not_runnable(text: str) -> str | None:
    """Reason a script cannot run unmodified against a UDP URI, or None."""
    if "uri_from_env" not in text:
        uris = re.findall(r"'(radio://[^']+)'", text)
        return f"URIs hard-coded ({len(uris)} radio:// URIs), no env var or option to change them"
    if "input(" in text:
        return "waits for keyboard input (interactive measurement procedure)"
    return None


class Track:
    """Samples one drone's ground truth every 20 ms while a script runs."""

    def __init__(self, radio, uri):
        self.radio, self.uri = radio, uri
        self.zmax, self.path, self.last = 0.0, 0.0, radio.true_state(uri)
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self):
        while not self._stop.wait(0.02):
            s = self.radio.true_state(self.uri)
            (x0, y0, _), (x1, y1, z1) = self.last["pos"], s["pos"]
            self.path += math.hypot(x1 - x0, y1 - y0)
            self.zmax = max(self.zmax, z1)
            self.last = s

    def stop(self) -> dict:
        self._stop.set()
        self._th.join()
        return self.last


def run_one(script: Path, radio, uri_udp, uri_sim, timeout) -> dict:
    radio.reboot(uri_sim)                      # every script starts from a freshly booted drone
    track = Track(radio, uri_sim)
    env = dict(os.environ, CFLIB_URI=uri_udp, PYTHONUNBUFFERED="1")
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as cwd:
        try:
            p = subprocess.run([sys.executable, str(script)], cwd=cwd, env=env, capture_output=True,
                               text=True, timeout=timeout)
            rc, out = p.returncode, (p.stdout + p.stderr)
        except subprocess.TimeoutExpired as e:
            rc = "timeout"
            out = ((e.stdout or b"").decode(errors="replace") + (e.stderr or b"").decode(errors="replace"))
    wall = time.monotonic() - t0
    end = track.stop()
    lines = [ln for ln in out.strip().splitlines() if ln.strip()]
    return dict(rc=rc, wall=wall, zmax=track.zmax, path=track.path, end=end["pos"], armed=end["armed"],
                crashed=end["crashed"], locked=end["locked"], last=lines[-1][:160] if lines else "",
                lines=len(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--examples", type=Path, default=None)
    ap.add_argument("--only", default="", help="comma-separated script names (without .py)")
    ap.add_argument("--timeout", type=float, default=90.0)
    a = ap.parse_args(argv)
    root = a.examples or default_examples()
    if not root.is_dir():
        print(f"{root}: no such examples folder", file=sys.stderr)
        return 2
    scripts = sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)
    if a.only:
        keep = set(a.only.split(","))
        scripts = [p for p in scripts if p.stem in keep]
    radio = MockRadio(seed=0)
    uri_sim = "radio://0/80/2M/E7E7E7E7E7"
    radio.add_drone(uri_sim)
    server = SitlServer(radio, base_port=PORT).start()
    uri_udp = f"udp://127.0.0.1:{PORT}"
    print(f"{len(scripts)} scripts from {root}; drone served on {uri_udp}")
    try:
        for s in scripts:
            name = str(s.relative_to(root))
            reason = why_not_runnable(s.read_text())
            if reason:
                print(f"\n{name}: NOT RUN: {reason}")
                continue
            r = run_one(s, radio, uri_udp, uri_sim, a.timeout)
            x, y, z = r["end"]
            print(f"\n{name}: exit {r['rc']}, {r['wall']:.1f} s; drone: highest {r['zmax']:.2f} m, "
                  f"path {r['path']:.2f} m, ended at ({x:.2f}, {y:.2f}, {z:.2f}), armed={r['armed']} "
                  f"crashed={r['crashed']} locked={r['locked']}; {r['lines']} output lines, "
                  f"last: {r['last']!r}")
    finally:
        server.close()
        radio.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
