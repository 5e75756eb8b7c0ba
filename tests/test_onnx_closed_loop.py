"""Closed loop: the deployed ONNX path flies the same episodes as the torch model -- until float
rounding, amplified by the flock's dynamics, makes them part.

Per tick the two paths agree to ~1e-5 in u (tests/test_export.py). In closed loop the world feeds
each path its own states back, and the flock is chaotic: a 1e-10 m difference after one tick grows
roughly tenfold every 50-100 ticks. The same happens between two ONNX runs that differ only in
batching (one call for all drones vs one call per drone), so this is float32 arithmetic, not a
deployment difference. `pytest -s` prints the growth table (over the first 300 ticks: both pairs
have parted over 1e4-fold from tick 10 by then: all the test needs).

With the same weights in float64 on both sides (`crazyflock export --precision float64`,
`crazyflock sim --precision float64`), the first tick differs by ~1e-16 m instead of ~1e-10 m:
the deployed path (radio emulator, observe, one ONNX call per tick) computes the torch model's
policy to float64 rounding, and the two fly the same episodes for far longer (the same
exponential growth, from a smaller start: ~1e-6 m after 600 ticks, centimetres after 1200).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from crazyflock.evaluate import run_trials  # noqa: E402
from crazyflock.policy import OnnxController, PerDrone  # noqa: E402
from crazyflock.world.scenario import training_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FOLDER, ONNX = ROOT / "models" / "stgnn_l3", ROOT / "models" / "stgnn_l3.onnx"
TICKS = (1, 10, 50, 100, 200, 300, 600, 900, 1200)
CHAOS_TICKS = TICKS[:6]   # float32 paths: parted > 1e4-fold from tick 10 by tick 300 (~1e-3 m)


def _need_shipped():
    if not (FOLDER / "weights.pt").is_file() or not ONNX.is_file():
        pytest.skip("models/stgnn_l3(.onnx) not shipped yet")
    meta = json.loads((FOLDER / "metadata.json").read_text())
    src = OnnxController(ONNX).metadata.get("source")
    assert src == json.loads(json.dumps(meta, sort_keys=True, default=str)), (
        f"{ONNX} was not exported from the current {FOLDER}: run `crazyflock export --all models`")


class _PerDrone(OnnxController):
    """The same ONNX file, one InferenceSession.run per drone."""

    def make_backend(self):
        return PerDrone(super().make_backend())


@pytest.mark.slow
def test_closed_loop_divergence_is_float_chaos():
    _need_shipped()
    from crazyflock.learn.controller import TorchController

    s = training_scenario(20, steps=max(CHAOS_TICKS))
    runs = {name: run_trials(s, ctrl, 2, seed=0, record=True, progress=False) for name, ctrl in (
        ("torch", TorchController(FOLDER, backend="torch")), ("onnx", OnnxController(ONNX)),
        ("onnx-per-drone", _PerDrone(ONNX)))}
    gap = {pair: np.abs(runs[pair[0]].traj - runs[pair[1]].traj).max(axis=(1, 2, 3))
           for pair in (("torch", "onnx"), ("onnx", "onnx-per-drone"))}
    print("\nmax |p_a - p_b| (m) over 2 episodes x 20 drones, after t ticks")
    print("t      " + "  ".join(f"{a} vs {b}" for a, b in gap))
    for t in CHAOS_TICKS:
        print(f"{t:<6} " + "  ".join(f"{g[t]:>{len(a) + len(b) + 4}.2e}" for (a, b), g in gap.items()))
    for g in gap.values():
        assert g[1] < 1e-8                       # one tick: rounding only
        assert g[100] < 1e-3                     # still the same flight after 1 s
    # both pairs part at a similar pace: batching alone is enough to do it
    assert gap[("onnx", "onnx-per-drone")][max(CHAOS_TICKS)] > 100 * gap[("onnx", "onnx-per-drone")][10]


@pytest.mark.slow
def test_float64_paths_fly_the_same_episodes(tmp_path):
    """Same seed, full-length episodes: torch float64 vs the float64 ONNX export."""
    _need_shipped()
    from crazyflock.learn.controller import TorchController
    from crazyflock.learn.export import export_folder

    f64 = tmp_path / "stgnn_l3_f64.onnx"
    report = export_folder(FOLDER, f64, precision="float64")
    assert report["precision"] == "float64"
    assert report["max_abs_err_trajectory"] < 1e-9          # open loop, vs the float64 torch model
    onnx64 = OnnxController(f64)
    assert onnx64.metadata["precision"] == "float64"
    s = training_scenario(20, steps=max(TICKS))
    a = run_trials(s, TorchController(FOLDER, precision="float64"), 2, seed=0, record=True,
                   progress=False)
    b = run_trials(s, onnx64, 2, seed=0, record=True, progress=False)
    gap = np.abs(a.traj - b.traj).max(axis=(1, 2, 3))
    print("\nfloat64: max |p_torch - p_onnx| (m) over 2 episodes x 20 drones, after t ticks")
    for t in TICKS:
        print(f"{t:<6} {gap[t]:.2e}")
    assert gap[1] < 1e-14                        # one tick: float64 rounding only
    assert gap[300] < 1e-6                       # float32 paths are ~1e-3 m apart by then
    assert gap[600] < 1e-4
    assert a.summary()["completion_rate"] == b.summary()["completion_rate"]
