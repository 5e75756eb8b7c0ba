"""Run cflib's own example scripts, unmodified, against the twin over UDP (as `crazyflock sitl`).

    .venv/bin/python tools/cflib_examples.py [--examples DIR] [--only NAME,...] [--timeout 90]

DIR defaults to the `examples/` folder that the installed cflib wheel ships into site-packages.
This process serves the drones exactly as `crazyflock sitl` does (MockRadio + SitlServer on
udp://127.0.0.1:19850+i), so that it can also record their ground truth. Each example runs in its
own subprocess, in a scratch directory (they write ./cache), with only its URI changed, through
the CFLIB_URI environment variable cflib's uri_helper reads. A script that waits for keyboard
input is not started. A script whose radio:// URIs are hard-coded cannot reach a UDP drone
unmodified; it is run instead, still unmodified, in a child interpreter that first installs the
in-process mock driver with one drone per URI it names (1 m apart on a square), which is how the
twin serves a radio:// URI. Per script it prints: exit status, wall time, what each drone did
(highest point, horizontal path length, where it ended, armed / crashed / locked at the end) and
the last line the script printed.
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


def hard_coded_uris(text: str) -> list[str]:
    """The radio:// URIs of a script that offers no env var / option for its URI ([] if it does)."""
    return [] if "uri_from_env" in text else re.findall(r"'(radio://[^']+)'", text)


def why_not_runnable(text: str) -> str | None:
    """Reason a script cannot run unattended at all, or None."""
    if "input(" in text:
        return "waits for keyboard input (interactive measurement procedure)"
    if "uri_from_env" not in text and not hard_coded_uris(text):
        return "names no URI this tool can serve"
    return None


BOOTSTRAP = """
import json, runpy, sys, threading
sys.path.insert(0, {root!r})
from crazyflock.radio import MockRadio
script, layout = sys.argv[1], json.loads(sys.argv[2])
radio = MockRadio(seed=0)
for uri, x, y in layout:
    radio.add_drone(uri, position=(x, y, 0.0))
radio.install()                      # before the script's init_drivers(): the mock stays first
stats = {{u: [0.0, 0.0, radio.true_state(u)] for u, _, _ in layout}}
stop = threading.Event()
def track():
    while not stop.wait(0.02):
        for u, st in stats.items():
            s = radio.true_state(u)
            (x0, y0, _), (x1, y1, z1) = st[2]["pos"], s["pos"]
            st[0] = max(st[0], z1); st[1] += ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5; st[2] = s
threading.Thread(target=track, daemon=True).start()
sys.argv = [script]
try:
    runpy.run_path(script, run_name="__main__")
finally:
    stop.set()
    out = {{u: dict(zmax=st[0], path=st[1], end=st[2]["pos"], armed=st[2]["armed"],
               crashed=st[2]["crashed"], locked=st[2]["locked"]) for u, st in stats.items()}}
    print("GROUND_TRUTH " + json.dumps(out), flush=True)
"""


def run_in_process(script: Path, uris: list[str], timeout) -> dict:
    """Run `script` unmodified in a child interpreter whose cflib has the mock driver installed."""
    import json
    layout = [[u, (-0.5, 0.5, 0.5, -0.5)[k % 4] + 2.0 * (k // 4), (0.5, 0.5, -0.5, -0.5)[k % 4]]
              for k, u in enumerate(uris)]
    code = BOOTSTRAP.format(root=str(Path(__file__).resolve().parents[1]))
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as cwd:
        try:
            p = subprocess.run([sys.executable, "-c", code, str(script), json.dumps(layout)], cwd=cwd,
                               capture_output=True, text=True, timeout=timeout,
                               env=dict(os.environ, PYTHONUNBUFFERED="1"))
            rc, out = p.returncode, p.stdout + p.stderr
        except subprocess.TimeoutExpired as e:
            rc = "timeout"
            out = ((e.stdout or b"").decode(errors="replace") + (e.stderr or b"").decode(errors="replace"))
    truth = {}
    lines = []
    for ln in out.strip().splitlines():
        if ln.startswith("GROUND_TRUTH "):
            truth = json.loads(ln[len("GROUND_TRUTH "):])
        elif ln.strip() and "Could not save cache" not in ln:
            lines.append(ln)
    return dict(rc=rc, wall=time.monotonic() - t0, truth=truth, last=lines[-1][:160] if lines else "",
                lines=len(lines))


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
                lines=len(lines), out=out)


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
            text = s.read_text()
            reason = why_not_runnable(text)
            if reason:
                print(f"\n{name}: NOT RUN: {reason}")
                continue
            uris = hard_coded_uris(text)
            if uris:
                r = run_in_process(s, uris, a.timeout)
                print(f"\n{name}: URIs hard-coded, so run in process (mock driver serving {len(uris)} "
                      f"radio:// URIs): exit {r['rc']}, {r['wall']:.1f} s; {r['lines']} output lines, "
                      f"last: {r['last']!r}")
                for u, t in r["truth"].items():
                    x, y, z = t["end"]
                    print(f"  {u}: highest {t['zmax']:.2f} m, path {t['path']:.2f} m, ended at "
                          f"({x:.2f}, {y:.2f}, {z:.2f}), armed={t['armed']} crashed={t['crashed']} "
                          f"locked={t['locked']}")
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
