"""The twin's TOCs are stock firmware's: the generated table (sizes and a pinned sample), the
generator on a small hand-written firmware tree, and cflib's public API against the mock radio
(deck flags, the controller log group, persistent parameters across reconnect and reboot)."""

from __future__ import annotations

import errno
import json
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import cflib.crtp
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.mem import MemoryElement
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.crazyflie.syncLogger import SyncLogger
from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

from crazyflock.radio import MockRadio
from crazyflock.radio import toc as T

if not cflib.crtp.CLASSES:
    cflib.crtp.init_drivers()

ROOT = Path(__file__).resolve().parents[1]
GEN = ROOT / "tools" / "gen_firmware_toc.py"
URI = "radio://0/80/2M/E7E7E7E7B1"


# ------------------------------------------------------------------------------ the table
def test_table_size_and_sample_entries():
    assert T.FIRMWARE_COMMIT == "2a18fc299d7b48cf094d26c38a79f33dec64b5d7"
    assert (len(T.PARAM_TOC), len(T.LOG_TOC)) == (294, 516)
    assert sum(p.persistent for p in T.PARAM_TOC) == 136
    assert sum(p.ro for p in T.PARAM_TOC) == 38
    P = {p.full: (p.ctype, p.ro, p.persistent) for p in T.PARAM_TOC}
    ro, rw, pers = (True, False), (False, False), (False, True)   # (read-only, persistent)
    for name, ctype, flags in [("deck.bcZRanger", "uint8_t", ro), ("deck.bcFlow", "uint8_t", ro),
                               ("deck.bcFlow2", "uint8_t", ro), ("deck.bcLighthouse4", "uint8_t", ro),
                               ("ring.effect", "uint8_t", pers), ("ring.fadeColor", "uint32_t", rw),
                               ("health.startPropTest", "uint8_t", rw), ("pid_rate.roll_kp", "float", pers),
                               ("kalman.initialX", "float", rw), ("motion.disable", "uint8_t", rw),
                               ("system.selftestPassed", "int8_t", ro), ("posCtlPid.xVelMax", "float", pers),
                               ("cpu.id0", "uint32_t", ro)]:
        assert P[name] == (ctype, *flags), name
    L = {f"{v.group}.{v.name}": v.ctype for v in T.LOG_TOC}
    for name, ctype in [("controller.cmd_thrust", "float"), ("controller.pitchRate", "float"),
                        ("controller.ctr_yaw", "int16_t"), ("range.zrange", "uint16_t"),
                        ("range.front", "uint16_t"), ("motion.deltaX", "int16_t"),
                        ("motion.squal", "uint8_t"), ("health.motorPass", "uint8_t"),
                        ("ring.fadeTime", "float"), ("stateEstimateZ.quat", "uint32_t"),
                        ("pm.vbat", "float")]:
        assert L[name] == ctype, name
    assert "posCtlPid.xyVelMax" not in P and "sys.armed" not in L      # twin-only names are gone
    defaults = {p.full: p.default for p in T.PARAM_TOC}      # the firmware's own initial values
    assert defaults["ctrlMel.kp_xy"] == 0.4 and defaults["supervisor.prefltTimeout"] == 30000
    assert defaults["pid_rate.roll_kp"] == 250.0                  # the twin's (pidInit at runtime)
    decks = {p.name: p.default for p in T.PARAM_TOC if p.group == "deck"}
    assert decks.pop("bcLighthouse4") == 1 and set(decks.values()) == {0.0}


def test_shipped_table_is_what_the_generator_writes(tmp_path):
    """The JSON's own layout round-trips through the generator's writer (a hand edit shows up)."""
    sys.path.insert(0, str(ROOT / "tools"))
    import gen_firmware_toc as G
    table = T.load_table()
    assert G._dump(table) == (ROOT / "crazyflock" / "radio" / T.TABLE_FILE).read_text()


FAKE_C = """
#include "param.h"
#define DEMO_KP 1.5f
static float gain = 2.5f;
static uint8_t fitted;
static struct { float kp; float ki; } pid = { .kp = DEMO_KP, .ki = 0.25 };
PARAM_GROUP_START(demo)
PARAM_ADD(PARAM_FLOAT | PARAM_PERSISTENT, gain, &gain)   /* persistent, default 2.5 */
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcDemo, &fitted)
PARAM_ADD(PARAM_FLOAT, kp, &pid.kp)
PARAM_ADD(PARAM_FLOAT, ki, &pid.ki)
#ifdef CONFIG_DEMO_EXTRA
PARAM_ADD(PARAM_INT16, extra, &extra)
#else
PARAM_ADD(PARAM_UINT16, plain, &plain)
#endif
PARAM_GROUP_STOP(demo)
LOG_GROUP_START(demo)
LOG_ADD_CORE(LOG_FLOAT, out, &out)
// LOG_ADD(LOG_UINT8, commented, &x)
#if defined(CONFIG_DEMO_EXTRA) && CONFIG_DEMO_LEVEL > 2
LOG_ADD(LOG_INT32, deep, &deep)
#endif
STATS_CNT_RATE_LOG_ADD(rate, &rate)
LOG_GROUP_STOP(demo)
"""


def _fake_firmware(root: Path, extra: bool):
    (root / "configs").mkdir(parents=True)
    (root / "configs" / "cf2_defconfig").write_text("CONFIG_DEMO_EXTRA=y\n" if extra else "")
    (root / "src" / "a").mkdir(parents=True)
    (root / "Kconfig").write_text("config DEMO_EXTRA\n    bool \"extra\"\n    default n\n"
                                  "config DEMO_LEVEL\n    int \"level\"\n    default 3\n"
                                  "config DEMO_OFF\n    bool \"off\"\n    default n\n")
    (root / "src" / "Kbuild").write_text("obj-y += a/\n")
    (root / "src" / "a" / "Kbuild").write_text("obj-y += demo.o\nobj-$(CONFIG_DEMO_OFF) += off.o\n")
    (root / "src" / "a" / "demo.c").write_text(FAKE_C)
    (root / "src" / "a" / "off.c").write_text("PARAM_GROUP_START(off)\nPARAM_ADD(PARAM_UINT8, x, &x)\n")


@pytest.mark.parametrize("extra", [False, True])
def test_generator_reads_declarations_under_the_build_config(tmp_path, extra):
    fw = tmp_path / "fw"
    _fake_firmware(fw, extra)
    out = tmp_path / "toc.json"
    run = subprocess.run([sys.executable, str(GEN), str(fw), "-o", str(out)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    table = json.loads(out.read_text())
    third = ["demo", "extra", "int16_t", [], 0.0] if extra else ["demo", "plain", "uint16_t", [], 0.0]
    assert table["params"] == [["demo", "gain", "float", ["persistent"], 2.5],
                               ["demo", "bcDemo", "uint8_t", ["core", "ro"], 0.0],
                               ["demo", "kp", "float", [], 1.5], ["demo", "ki", "float", [], 0.25], third]
    logs = [["demo", "out", "float", ["core"]]] + ([["demo", "deep", "int32_t", []]] if extra else [])
    assert table["logs"] == logs + [["demo", "rate", "float", []]]


def test_generator_rejects_a_tree_that_is_not_firmware(tmp_path):
    run = subprocess.run([sys.executable, str(GEN), str(tmp_path)], capture_output=True, text=True)
    assert run.returncode == 2
    want = f"{tmp_path}: not a crazyflie-firmware tree (needs src/ and configs/cf2_defconfig)"
    assert run.stderr.strip() == want


# ------------------------------------------------------------------------- through cflib
@pytest.fixture(scope="module")
def radio():
    r = MockRadio(seed=3)
    r.add_drone(URI, position=(0.0, 0.0, 0.0))
    r.install()
    yield r
    r.close()


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("toc"))


def connect(cache):
    scf = SyncCrazyflie(URI, cf=Crazyflie(rw_cache=cache))
    scf.open_link()
    scf.wait_for_params()
    return scf


def test_deck_flags_and_new_groups_read_through_cflib(radio, cache):
    scf = connect(cache)
    try:
        cf = scf.cf
        assert cf.param.get_value("deck.bcZRanger") == "0"
        assert cf.param.get_value("deck.bcFlow2") == "0"
        assert cf.param.get_value("deck.bcLighthouse4") == "1"
        assert cf.param.get_value("ring.effect") == "6"
        assert cf.param.get_value("ring.neffect") == "0"     # set by the LED ring's init: none fitted
        assert cf.mem.get_mems(MemoryElement.TYPE_I2C)            # the memory list was read ...
        assert not cf.mem.get_mems(MemoryElement.TYPE_DRIVER_LED)    # ... no LED-ring memory in it
        assert cf.param.get_value("health.startPropTest") == "0"
        n_param = sum(len(g) for g in cf.param.toc.toc.values())
        n_log = sum(len(g) for g in cf.log.toc.toc.values())
        assert (n_param, n_log) == (len(T.PARAM_TOC), len(T.LOG_TOC))
        el = cf.param.toc.get_element_by_complete_name("pid_rate.roll_kp")
        assert el.is_persistent() and el.get_readable_access() == "RW"
        assert not cf.param.toc.get_element_by_complete_name("stabilizer.estimator").is_persistent()
    finally:
        scf.close_link()


def test_controller_log_group_streams_the_thrust(radio, cache):
    scf = connect(cache)
    try:
        cf = scf.cf
        cf.supervisor.send_arming_request(True)
        lc = LogConfig("ctrl", 20)
        for v in ("controller.cmd_thrust", "stabilizer.thrust", "range.zrange", "motion.deltaX"):
            lc.add_variable(v)
        rows = []
        with SyncLogger(scf, lc) as lg:
            for _, data, _ in lg:
                cf.commander.send_velocity_world_setpoint(0, 0, 0.4, 0)
                rows.append(data)
                if len(rows) >= 40:
                    break
        cf.commander.send_stop_setpoint()
        for r in rows:
            assert r["controller.cmd_thrust"] == pytest.approx(r["stabilizer.thrust"], rel=1e-6)
        assert max(r["controller.cmd_thrust"] for r in rows) > 10000      # motors on: PWM-scale thrust
        assert {r["range.zrange"] for r in rows} == {0}                    # no z-ranger fitted
        assert {r["motion.deltaX"] for r in rows} == {0}
    finally:
        scf.close_link()
    radio.reboot(URI)


def _call(fn, name):
    """Run a cflib persistent_* call and wait for its callback's value."""
    got, ev = [], threading.Event()
    fn(name, lambda _n, v: (got.append(v), ev.set()))
    assert ev.wait(5.0), f"no answer to {fn.__name__}({name})"
    return got[0]


def _set(cf, name, value):
    ev = threading.Event()
    g, n = name.split(".")
    cb = lambda _n, _v: ev.set()  # noqa: E731
    cf.param.add_update_callback(group=g, name=n, cb=cb)
    cf.param.set_value(name, value)
    assert ev.wait(5.0)
    cf.param.remove_update_callback(group=g, name=n, cb=cb)


def test_persistent_params_survive_reconnect_and_reboot(radio, cache):
    name = "pid_rate.roll_kp"
    scf = connect(cache)
    try:
        cf = scf.cf
        state = _call(cf.param.persistent_get_state, name)
        assert (state.is_stored, state.default_value, state.stored_value) == (False, 250.0, None)
        _set(cf, name, 180.5)
        assert _call(cf.param.persistent_store, name) is True
        _set(cf, name, 190.0)                                   # live value, not stored
        state = _call(cf.param.persistent_get_state, name)
        assert (state.is_stored, state.default_value, state.stored_value) == (True, 250.0, 180.5)
        with pytest.raises(AttributeError):                    # cflib: not marked persistent
            cf.param.persistent_store("stabilizer.estimator", lambda *_: None)
    finally:
        scf.close_link()
    scf = connect(cache)                                        # reconnect: the live value stays
    try:
        assert float(scf.cf.param.get_value(name)) == 190.0
    finally:
        scf.close_link()
    radio.reboot(URI)                                           # reboot: the stored value is loaded
    scf = connect(cache)
    try:
        cf = scf.cf
        assert float(cf.param.get_value(name)) == 180.5
        assert float(cf.param.get_value("pid_rate.pitch_kp")) == 250.0
        assert _call(cf.param.persistent_clear, name) is True
        assert _call(cf.param.persistent_clear, name) is False  # nothing stored any more
        assert _call(cf.param.persistent_get_state, name).is_stored is False
    finally:
        scf.close_link()
    radio.reboot(URI)
    scf = connect(cache)
    try:
        assert float(scf.cf.param.get_value(name)) == 250.0
    finally:
        scf.close_link()


def test_firmware_answers_for_params_that_are_not_persistent(radio, cache):
    """Raw MISC requests cflib refuses client-side: the firmware's answers (ENOENT on store,
    'not stored' plus the default on state, no default for read-only)."""
    scf = connect(cache)
    try:
        cf = scf.cf
        replies, ev = {}, threading.Event()

        def on_param(pk):
            if pk.channel == 3 and pk.data[0] in (3, 4, 8):
                replies[pk.data[0]] = bytes(pk.data)
                ev.set()
        cf.add_port_callback(CRTPPort.PARAM, on_param)
        est = cf.param.toc.get_element_by_complete_name("stabilizer.estimator").ident
        ro = cf.param.toc.get_element_by_complete_name("deck.bcZRanger").ident
        for cmd, ident in ((3, est), (4, est), (8, ro)):
            ev.clear()
            pk = CRTPPacket()
            pk.set_header(CRTPPort.PARAM, 3)
            pk.data = struct.pack("<BH", cmd, ident)
            cf.send_packet(pk)
            deadline = time.monotonic() + 5.0
            while cmd not in replies and time.monotonic() < deadline:
                ev.wait(0.1)
        cf.remove_port_callback(CRTPPort.PARAM, on_param)
        assert replies[3] == struct.pack("<BHB", 3, est, errno.ENOENT)
        assert replies[4] == struct.pack("<BHBB", 4, est, 0, 2)       # not stored, default 2 (Kalman)
        assert replies[8] == struct.pack("<BHB", 8, ro, errno.ENOENT)
    finally:
        scf.close_link()


def test_toc_cache_hit_keeps_persistent_flags(radio, cache):
    """The second connect reads the TOCs from cflib's cache (keyed by CRC) and still learns which
    params are persistent (cflib asks for the extended types after every TOC)."""
    sent = []
    cf = Crazyflie(rw_cache=cache)
    cf.packet_sent.add_callback(lambda pk: sent.append((pk.port, pk.channel, pk.data[0] if pk.data else -1)))
    with SyncCrazyflie(URI, cf=cf) as scf:
        scf.wait_for_params()
        assert cf.param.toc.get_element_by_complete_name("ring.effect").is_persistent()
    assert (CRTPPort.PARAM, 0, 2) not in sent and (CRTPPort.LOGGING, 0, 2) not in sent   # no item requests
    assert sum(1 for s in sent if s == (CRTPPort.PARAM, 3, 7)) == sum(p.persistent for p in T.PARAM_TOC)


def test_cflib_persistent_params_example_runs_unmodified(tmp_path):
    """cflib's own examples/parameters/persistent_params.py (shipped in the cflib wheel) against
    the UDP SITL server, only its URI set through CFLIB_URI: store and clear of ring.effect."""
    sys.path.insert(0, str(ROOT / "tools"))
    import cflib_examples as E
    from crazyflock.radio.udp import SitlServer
    script = E.default_examples() / "parameters" / "persistent_params.py"
    if not script.exists():
        pytest.skip(f"{script}: this cflib install ships no examples")
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = MockRadio(seed=0)
    uri = "radio://0/80/2M/E7E7E7E7B2"
    r.add_drone(uri)
    server = SitlServer(r, base_port=port).start()
    try:
        res = E.run_one(script, r, f"udp://127.0.0.1:{port}", uri, timeout=120)
    finally:
        server.close()
        r.close()
    assert res["rc"] == 0, res["out"][-2000:]
    out = res["out"]
    assert "Persisted ring.effect!" in out and "Cleared ring.effect!" in out
    states = re.findall(r"ring\.effect: PersistentParamState\((.*)\)", out)
    assert states[-2:] == ["is_stored=True, default_value=6, stored_value=10",     # after store
                           "is_stored=False, default_value=6, stored_value=None"]  # after clear
