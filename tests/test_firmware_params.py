"""Firmware parameter sets: the file's own validation (exact errors), the all < type < drone
layering, and apply + read-back over cflib's Param API against the mock radio."""

from __future__ import annotations

import pytest

from crazyflock.errors import UserError
from crazyflock.station.params import apply_and_verify, load_param_file

URI = "radio://0/80/2M/E7E7E7E7A1"


def load(tmp_path, text):
    p = tmp_path / "p.yaml"
    p.write_text(text)
    return p, load_param_file(p)


@pytest.mark.parametrize("text,expected", [
    ("al:\n  a.b: 1\n", "al: unknown key (expected one of: all, types, drones)"),
    ("all:\n  stabilizer: 2\n",
     "all.stabilizer: 'stabilizer' is not a parameter name: expected group.name (as cflib names it)"),
    ("all:\n  stabilizer.estimator: kalman\n", "all.stabilizer.estimator: Input should be a valid"),
    ("types:\n  cf21:\n    pid_rate.yaw_kp: [1, 2]\n", "types.cf21.pid_rate.yaw_kp: Input should be a valid"),
    ("all:\n  a.b: .nan\n", "all.a.b: value must be finite (got nan)"),
    ("- 1\n", "expected a mapping with keys all / types / drones, got list"),
])
def test_invalid_param_file(tmp_path, text, expected):
    p = tmp_path / "p.yaml"
    p.write_text(text)
    with pytest.raises(UserError) as e:
        load_param_file(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}:{expected}") or msg.startswith(f"{p}: {expected}"), msg


def test_layers_all_type_drone(tmp_path):
    _, pf = load(tmp_path, "all:\n  a.x: 1\n  a.y: 1\n  a.z: 1\n"
                           "types:\n  t:\n    a.y: 2\n    a.z: 2\n"
                           f"drones:\n  {URI}:\n    a.z: 3\n    a.b: true\n")
    assert pf.resolve(URI, "t") == {"a.x": 1, "a.y": 2, "a.z": 3, "a.b": 1}
    assert pf.resolve("radio://0/80/2M/E7E7E7E7A2", "t") == {"a.x": 1, "a.y": 2, "a.z": 2}
    assert pf.resolve("radio://0/80/2M/E7E7E7E7A2", None) == {"a.x": 1, "a.y": 1, "a.z": 1}


@pytest.fixture(scope="module")
def cf(tmp_path_factory):
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    from crazyflock.radio import MockRadio

    cflib.crtp.init_drivers()
    radio = MockRadio(seed=0)
    radio.add_drone(URI, position=(0.0, 0.0, 0.0))
    radio.install()
    scf = SyncCrazyflie(URI, cf=Crazyflie(rw_cache=str(tmp_path_factory.mktemp("toc"))))
    scf.open_link()
    scf.wait_for_params()
    yield scf.cf
    scf.close_link()
    radio.uninstall()
    radio.close()


def test_apply_writes_and_reads_back(cf):
    assert apply_and_verify(cf, {"stabilizer.controller": 2, "commander.enHighLevel": 1}) == []
    assert cf.param.get_value("stabilizer.controller") == "2"
    assert apply_and_verify(cf, {"stabilizer.controller": 1}) == []


@pytest.mark.parametrize("wanted,problem", [
    ({"stabilizer.notAParam": 1},
     "stabilizer.notAParam: unknown parameter (not in this drone's firmware TOC)"),
    ({"deck.bcLighthouse4": 0}, "deck.bcLighthouse4: parameter is read-only"),
    ({"stabilizer.estimator": 300}, "stabilizer.estimator: 300 is outside uint8_t's range [0, 255]"),
    ({"stabilizer.estimator": 1.5}, "stabilizer.estimator: uint8_t parameter needs an integer, got 1.5"),
])
def test_apply_refuses(cf, wanted, problem):
    assert apply_and_verify(cf, wanted) == [problem]
