"""The twin's console (CRTP port 0) through cflib's cf.console.receivedChar: the boot log once
per power-up, and the supervisor's messages when the twin arms, disarms, locks and crashes."""

from __future__ import annotations

import threading
import time

import cflib.crtp
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.crtp.crtpstack import CRTPPacket

from crazyflock.radio import MockRadio
from crazyflock.radio import toc as T
from crazyflock.radio.console import CONSOLE_MAX, packets

if not cflib.crtp.CLASSES:
    cflib.crtp.init_drivers()

URI = "radio://0/80/2M/E7E7E7E7C1"


class Console:
    """Collects what cflib's console callback receives; wait_for() returns once `text` arrived."""

    def __init__(self, cf):
        self.text = ""
        self._cv = threading.Condition()
        cf.console.receivedChar.add_callback(self._on)

    def _on(self, s):
        with self._cv:
            self.text += s
            self._cv.notify_all()

    def wait_for(self, text, timeout=5.0) -> bool:
        deadline = time.monotonic() + timeout
        with self._cv:
            while text not in self.text:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True


@pytest.fixture
def radio(tmp_path):
    r = MockRadio(seed=5)
    r.add_drone(URI)
    r.install()
    r.cache = str(tmp_path)
    yield r
    r.close()


def open_cf(radio):
    cf = Crazyflie(rw_cache=radio.cache)
    con = Console(cf)
    scf = SyncCrazyflie(URI, cf=cf)
    scf.open_link()
    return scf, con


def test_packets_split_at_newline_or_30_bytes():
    out = packets("SYS: short\n" + "x" * 45 + "\n")
    assert out[0] == b"SYS: short\n"
    assert [len(p) for p in out[1:]] == [CONSOLE_MAX, 16] and out[-1].endswith(b"\n")
    assert b"".join(out).decode() == "SYS: short\n" + "x" * 45 + "\n"


def test_boot_log_once_per_power_up(radio):
    scf, con = open_cf(radio)
    try:
        assert con.wait_for("STAB: Starting stabilizer loop\n")
        lines = con.text.splitlines()
        assert lines[:2] == ["SYS: ----------------------------", "SYS: Crazyflie 2.1 is up and running!"]
        assert "DECK_CORE: 1 deck(s) found" in lines
        assert "DECK_CORE: Calling INIT on driver bcLighthouse4 for deck 0" in lines
        assert "SYS: Self test passed!" in lines
        # the CPU id the boot log prints is the one the cpu.* params report
        scf.wait_for_params()
        ids = [int(scf.cf.param.get_value(f"cpu.id{k}")) for k in (2, 1, 0)]
        assert "SYS: I am 0x%08X%08X%08X and I have 1024KB of flash!" % tuple(ids) in lines
        # the build line names the firmware tree the TOC came from, as system.c prints it
        local, tag = T.firmware_version(T.TABLE["describe"])
        assert f"SYS: Build {local}:{T.TABLE['commit'][:12]} ({tag}) CLEAN" in lines
    finally:
        scf.close_link()
    scf, con = open_cf(radio)                  # reconnect without power-cycling: no second boot log
    try:
        scf.wait_for_params()
        scf.cf.supervisor.send_arming_request(True)
        assert con.wait_for("SUP: Ready to fly\n")
        assert "up and running" not in con.text
    finally:
        scf.close_link()
    radio.reboot(URI)
    scf, con = open_cf(radio)
    try:
        assert con.wait_for("SYS: Crazyflie 2.1 is up and running!\n")
    finally:
        scf.close_link()


def test_arming_disarming_and_emergency_stop_messages(radio):
    scf, con = open_cf(radio)
    try:
        sup = scf.cf.supervisor
        assert con.wait_for("STAB: Starting stabilizer loop\n")
        sup.send_arming_request(True)
        assert con.wait_for("SUP: Ready to fly\n")
        sup.send_arming_request(False)
        assert con.wait_for("SUP: Disarming\n")
        sup.send_emergency_stop()
        assert con.wait_for("SUP: Locked, reboot required\n")
        sup.send_arming_request(True)          # locked: refused, so nothing is printed
        time.sleep(0.3)
        assert con.text.count("SUP: Ready to fly\n") == 1
    finally:
        scf.close_link()


def test_watchdog_lock_and_crash_messages(radio):
    scf, con = open_cf(radio)
    try:
        cf = scf.cf
        cf.supervisor.send_arming_request(True)
        assert con.wait_for("SUP: Ready to fly\n")
        cf.high_level_commander.takeoff(0.9, 0.9)
        time.sleep(1.2)
        cf.supervisor.send_arming_request(False)        # motors stop in the air: the drone falls
        assert con.wait_for("SUP: Crashed, recovery required\n")
        assert radio.true_state(URI)["crashed"]
        cf.supervisor.send_emergency_stop_watchdog()    # never refreshed: the supervisor locks
        assert con.wait_for("SUP: Locked, reboot required\n")
        assert "SUP: Locked" not in con.text.split("SUP: Crashed")[0]
    finally:
        scf.close_link()


def test_commander_watchdog_shutdown_prints_the_lock(radio):
    """Setpoints stop while flying: the watchdog levels out (nothing printed, as the firmware),
    then after 2 s stops the motors and locks the supervisor, which prints its message."""
    scf, con = open_cf(radio)
    try:
        cf = scf.cf
        cf.supervisor.send_arming_request(True)
        assert con.wait_for("SUP: Ready to fly\n")
        for _ in range(60):                              # ~0.6 s climbing at 0.5 m/s
            cf.commander.send_velocity_world_setpoint(0, 0, 0.5, 0)
            time.sleep(0.01)
        assert radio.true_state(URI)["flying"]
        assert con.wait_for("SUP: Locked, reboot required\n", timeout=6.0)
        assert radio.true_state(URI)["locked"]
    finally:
        scf.close_link()


@pytest.mark.parametrize("describe, local, tag", [
    ("2026.08-2-g2a18fc299d7b", "2", "2026.08 +2"),     # two commits past a release
    ("2026.08", "0", "2026.08"),                        # a release
    ("2026.08-rc1-3-g0123456789ab", "3", "2026.08-rc1 +3"),
    (None, "0", "NA"),                                  # a shallow tree: versionTemplate's fallback
])
def test_firmware_version_as_version_template_makes_it(describe, local, tag):
    assert T.firmware_version(describe) == (local, tag)


def test_platform_answers_the_build_tag_cfclient_shows(radio):
    """cfclient's About box asks port 13 channel 1 command 1 (platformservice.c's
    getFirmwareVersion) and shows the V_STAG it answers: the TOC's firmware tree, not a twin's name."""
    scf, _ = open_cf(radio)
    got = threading.Event()
    answer = {}

    def on_platform(pk):
        if pk.channel == 1 and pk.data and pk.data[0] == 1:
            answer["tag"] = bytes(pk.data[1:]).decode()
            got.set()
    try:
        scf.cf.add_port_callback(13, on_platform)
        pk = CRTPPacket()
        pk.set_header(13, 1)
        pk.data = (1,)
        scf.cf.send_packet(pk)
        assert got.wait(5.0)
    finally:
        scf.close_link()
    assert answer["tag"] == T.firmware_version(T.TABLE["describe"])[1] != "NA"
