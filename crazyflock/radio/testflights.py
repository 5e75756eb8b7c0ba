"""The dry-run flights the tests fly and tools/flight_truth.py replays, built in one place so that
a tool's "case" is the test's flight: a hand-built linear policy (no trained model), the paper's
six_obstacle shortened for tests, and the named cases (`CASES`).

The policy is a DroneStep-shaped ONNX graph, u = X_i W (neighbour and obstacle repulsion,
damping, pull to the leader), run through the same PolicyRunner as the shipped STGNN; building it
needs the `onnx` package (the train / dev extra). The flights start from the checkout's
flights/six_obstacle.yaml and firmware_params/ (run from a checkout, as the tests and tools are).
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]        # the checkout
SIX = ROOT / "flights" / "six_obstacle.yaml"
PARAMS = ROOT / "firmware_params" / "cf21_lighthouse.yaml"

CAMPAIGN_DRONES = [1, 2, 4, 5]   # of six_obstacle: a 2 x 2 block, to keep the fault campaign quick
LH_DROPOUT_DRONE = "radio://1/60/2M/E7E7E7E705"   # cf05: its Lighthouse lost mid-flock
LH_DROPOUT = {"lighthouse_dropout_at_s": 12.0, "lighthouse_dropout_s": 30.0}
JITTER_SEED = 310
JITTER_LINK = {"latency_ms": 150.0, "jitter_ms": 50.0}   # every drone, both ways
JITTER_DELAY_LIMIT_MS = 250.0    # safety.max_link_delay_ms that accepts it (the default refuses it)
SLOW_AT_S = 10.0                 # simulated s after the first connect: mid-flock (8.35 s to 13.0 s)
SLOW_LINK = {"latency_ms": 60.0, "latency_at_s": SLOW_AT_S}   # a link that slows in the air


def linear_weights(ka_v=3.0, ka_r=4.0, kb_v=1.0, kb_r=3.0, kb_t=2.0, kg_v=3.0,
                   kg_p=3.0) -> np.ndarray:
    """W (18, 2) on X_i = [x_a (dv, dp/r, dp/r^2), x_b (same), x_g (same)] (crazyflock.observe)."""
    w = np.zeros((18, 2))
    w[10, 1], w[11, 0] = kb_t, -kb_t   # swirl: slide round an obstacle instead of stalling behind it
    for ax in range(2):
        w[0 + ax, ax] = -ka_v    # match neighbours' velocity
        w[4 + ax, ax] = ka_r     # push away from close neighbours (dp / r^2)
        w[6 + ax, ax] = -kb_v    # damp towards obstacle beta agents
        w[10 + ax, ax] = kb_r    # push away from obstacles
        w[12 + ax, ax] = -kg_v   # match the leader's velocity
        w[14 + ax, ax] = -kg_p   # unit pull towards the leader
    return w


def linear_policy(path, dt=0.01, rc=1.0, w=None) -> Path:
    """A DroneStep-shaped ONNX file with crazyflock metadata: u = obs W; message, memory = 0."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from crazyflock.policy import FORMAT, OBS_SPEC

    w = linear_weights() if w is None else w
    f = TensorProto.FLOAT
    inits = [numpy_helper.from_array(w.astype(np.float32), "W"),
             numpy_helper.from_array(np.zeros((18, 1), np.float32), "Z")]
    nodes = [helper.make_node("MatMul", ["obs", "W"], ["u"]),
             helper.make_node("MatMul", ["obs", "Z"], ["message"]),
             helper.make_node("Mul", ["memory", "memory"], ["sq"]),
             helper.make_node("Sub", ["sq", "sq"], ["memory_out"]),
             helper.make_node("ReduceSum", ["inbox"], ["_i"], keepdims=0),
             helper.make_node("ReduceSum", ["inbox_mask"], ["_m"], keepdims=0)]
    inputs = [helper.make_tensor_value_info("obs", f, ["D", 18]),
              helper.make_tensor_value_info("memory", f, ["D", 1]),
              helper.make_tensor_value_info("inbox", f, ["D", "K", 1]),
              helper.make_tensor_value_info("inbox_mask", f, ["D", "K"])]
    outputs = [helper.make_tensor_value_info("u", f, ["D", 2]),
               helper.make_tensor_value_info("message", f, ["D", 1]),
               helper.make_tensor_value_info("memory_out", f, ["D", 1])]
    graph = helper.make_graph(nodes, "linear_drone_step", inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 8
    helper.set_model_props(model, {
        "format": FORMAT, "kind": "linear-test", "L": "1", "dt": str(dt), "rc": str(rc),
        "observation_spec": OBS_SPEC, "message_dim": "1", "memory_dim": "1",
        "inputs": "obs,memory,inbox,inbox_mask", "outputs": "u,message,memory_out"})
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return Path(path)


def merge(base: dict, over: dict) -> dict:
    """`base` with `over` merged in, nested dicts key by key (a copy)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def short_flight(folder: Path, model: Path, **over) -> Path:
    """six_obstacle, shortened for tests (faster leader), with the test policy, written to
    folder/<name>.yaml. The post sits a little off the leader's line (the linear test policy has
    a symmetric dead spot behind a post dead ahead; the trained policy does not need this)."""
    spec = yaml.safe_load(SIX.read_text())
    spec = merge(spec, {"model": str(model), "firmware_params": str(PARAMS),
                        "obstacles": [{"center": [0.0, 0.12], "radius": 0.3}],
                        "arena": {"min": [-2.5, -2.0, 0.0], "max": [3.0, 2.0, 1.6]},
                        "leader": {"speed": 0.7}, "takeoff_s": 2.0, "hover_s": 2.5,
                        "land_s": 2.0, "safety": {"max_speed_mps": 1.0}})
    spec = merge(spec, over)
    path = Path(folder) / f"{spec['name']}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def lighthouse_dropout_flight(folder: Path, model: Path, action: str) -> Path:
    """The short flight with cf05's Lighthouse lost mid-flock (safety.on_position_lost: action)."""
    return short_flight(folder, model, name=f"lhdrop_{action}", safety={"on_position_lost": action},
                        dry_run={"drones": {LH_DROPOUT_DRONE: dict(LH_DROPOUT)}})


def campaign_flight(folder: Path, model: Path, name: str = "campaign") -> Path:
    """The fault campaign's flight: short (the faults matter, not the path), four drones."""
    path = short_flight(folder, model, name=name, takeoff_s=1.5, hover_s=1.0, land_s=1.5,
                        leader={"speed": 0.85, "waypoints": [[-0.2, 0.0]]})
    spec = yaml.safe_load(path.read_text())
    spec["drones"] = [spec["drones"][i - 1] for i in CAMPAIGN_DRONES]
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def jitter_flight(folder: Path, model: Path) -> Path:
    """The campaign's flight on a 150 + 50 ms link (every drone, seed JITTER_SEED), with the
    link-delay limit raised to accept it (test_latency_with_jitter_lands_and_is_reproducible)."""
    path = campaign_flight(folder, model, name="jitter")
    spec = yaml.safe_load(path.read_text())
    spec["dry_run"].update(drones={}, seed=JITTER_SEED, all=dict(JITTER_LINK))
    spec["safety"]["max_link_delay_ms"] = JITTER_DELAY_LIMIT_MS
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def slow_link_flight(folder: Path, model: Path, who: str = "all") -> Path:
    """The short flight whose links (`all`, or one drone's label such as `cf03`) get 60 ms slower
    mid-flock (test_a_link_that_slows_in_the_air_lands_all)."""
    if who == "all":
        faults = {"all": dict(SLOW_LINK)}
    else:
        uri = yaml.safe_load(SIX.read_text())["drones"][int(who[2:]) - 1]["uri"]
        faults = {"drones": {uri: dict(SLOW_LINK)}}
    return short_flight(folder, model, name=f"slowair_{who}", dry_run=faults)


# name -> (the test it is, its flight file from (folder, model))
CASES = {
    "lhdrop-land": ("tests/test_fly.py::test_lighthouse_dropout_drops_that_drone[land]",
                    lambda d, m: lighthouse_dropout_flight(d, m, "land")),
    "jitter": ("tests/test_fault_campaign.py::test_latency_with_jitter_lands_and_is_reproducible",
               jitter_flight),
    "slowlink": ("tests/test_fly.py::test_a_link_that_slows_in_the_air_lands_all[all]",
                 slow_link_flight),
}


def case_flight(name: str, folder: Path) -> Path:
    """The flight file of the named case (`CASES`) and its linear policy, written to `folder`."""
    folder = Path(folder)
    return CASES[name][1](folder, linear_policy(folder / "linear.onnx"))
