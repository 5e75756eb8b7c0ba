"""Smoke test of tools/bench_station.py: a few ticks of the station bench and of the mock bench
run and print their tables (figures are not asserted: they depend on the machine)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_station_runs_a_short_flight_and_the_mock(tmp_path):
    env = {**os.environ, "CRAZYFLOCK_TOC_CACHE": str(tmp_path / "toc")}
    res = subprocess.run([sys.executable, str(ROOT / "tools" / "bench_station.py"), "--n", "3",
                          "--flock-s", "0.3", "--mock-n", "2", "--mock-seconds", "0.3"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    out = res.stdout
    # station table: the N = 3 flight went through every phase of the real tick loop and landed
    row = next(line for line in out.splitlines() if re.match(r"\s*3\s+\d+\s+\d+\s", line))
    assert row.rstrip().endswith("0 (flight complete)"), row
    ticks, policy_ticks = map(int, row.split()[1:3])
    assert 0 < policy_ticks < ticks
    nums = [float(x) for x in row.split("|")[1].split()[:5]]      # stage CPU per tick, ms
    assert all(x >= 0.0 for x in nums[:4]) and nums[0] > 0.0     # PolicyRunner.step ran
    # mock table: both drones streamed state packets through cflib
    mrow = next(line for line in out.split("2. mock radio")[1].splitlines() if re.match(r"\s*2\s", line))
    sim_ms, _, _, _, packets_s, proc = map(float, mrow.split()[1:7])
    assert sim_ms > 0.0 and packets_s > 0.0 and proc > 0.0


def test_bench_station_repeat_interleaves_the_flights_and_gives_their_median(tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "tools" / "bench_station.py"), "--n", "2", "3",
                          "--flock-s", "0.2", "--repeat", "2", "--mock-n"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    rows = [line.split()[0] for line in res.stdout.splitlines() if re.match(r"\s*[23]\s+\d+\s+\d+\s", line)]
    assert rows == ["2", "3", "2", "3"]                          # one row per flight, N interleaved
    for n in (2, 3):
        assert re.search(rf"N = {n}: median of 2 flights: cpu p50 [0-9.]+, cpu p99 [0-9.]+", res.stdout)
    bad = subprocess.run([sys.executable, str(ROOT / "tools" / "bench_station.py"), "--repeat", "0"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2 and "--repeat: expected >= 1" in bad.stderr and "Traceback" not in bad.stderr
