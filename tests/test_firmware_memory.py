"""The twin's memory subsystem through cflib's public `cf.mem` API (MockRadio as in test_radio):
EEPROM config block, the Lighthouse deck's 1-wire memory, the memory tester, the deck memory,
trajectory memory and the Lighthouse geometry / calibration, with what survives a reconnect and
what survives a reboot."""

from __future__ import annotations

import threading

import cflib.crtp
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.mem import (LighthouseBsCalibration, LighthouseBsGeometry, LighthouseMemHelper,
                                 MemoryElement)
from cflib.crazyflie.mem.deck_memory import SyncDeckMemoryManager
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.crazyflie.syncLogger import SyncLogger
from cflib.crtp.crtpstack import CRTPPacket
from cflib.utils.callbacks import Syncer
from cflib.utils.power_switch import PowerSwitch

from crazyflock.radio import MockRadio
from crazyflock.radio.power import BOOT_S

if not cflib.crtp.CLASSES:
    cflib.crtp.init_drivers()

URI = "radio://0/42/1M/E7E7E7E7A3"


@pytest.fixture
def radio():
    r = MockRadio(seed=3)
    r.add_drone(URI)
    r.install()
    yield r
    r.close()


def connect(cache):
    return SyncCrazyflie(URI, cf=Crazyflie(rw_cache=str(cache)))


def one(cf, mem_type):
    (mem,) = cf.mem.get_mems(mem_type)
    return mem


def updated(mem):
    """mem.update(cb) made synchronous (I2C / 1-wire elements)."""
    done = threading.Event()
    mem.update(lambda _m: done.set())
    assert done.wait(5.0), "memory update never finished"
    return mem


def raw_read(cf, mem, addr, n):
    """cf.mem.read made synchronous: the bytes, or None when the drone answered a failure."""
    result, done = {}, threading.Event()

    def ok(m, a, data):
        if m.id == mem.id:
            result["data"] = bytes(data)
            done.set()

    def failed(m, a, data):
        if m.id == mem.id:
            result["data"] = None
            done.set()

    cf.mem.mem_read_cb.add_callback(ok)
    cf.mem.mem_read_failed_cb.add_callback(failed)
    try:
        assert cf.mem.read(mem, addr, n)
        assert done.wait(5.0), "no answer to a memory read"
    finally:
        cf.mem.mem_read_cb.remove_callback(ok)
        cf.mem.mem_read_failed_cb.remove_callback(failed)
    return result["data"]


def lh_read(helper_fn):
    done, out = threading.Event(), {}
    helper_fn(lambda data: (out.update(data), done.set()))
    assert done.wait(10.0)
    return out


def lh_write(helper_fn, data):
    done, out = threading.Event(), []
    helper_fn(data, lambda ok: (out.append(ok), done.set()))
    assert done.wait(10.0)
    return out[0]


def test_memories_listed_in_stock_firmware_order(radio, tmp_path):
    with connect(tmp_path) as scf:
        mems = [(m.id, m.type, m.size) for m in scf.cf.mem.mems]
    assert mems == [(0, MemoryElement.TYPE_I2C, 0x1FFF), (1, MemoryElement.TYPE_TRAJ, 4096),
                    (2, MemoryElement.TYPE_MEMORY_TESTER, 0x1000), (3, MemoryElement.TYPE_1W, 112),
                    (4, MemoryElement.TYPE_DECK_MEMORY, 5 * 0x10000000),
                    (5, MemoryElement.TYPE_LH, 0x1000 + 4 * 61)]


def write_config(scf, **elements):
    eeprom = updated(one(scf.cf, MemoryElement.TYPE_I2C))
    eeprom.elements.update(elements)
    syncer = Syncer()
    eeprom.write_data(syncer.success_cb)
    syncer.wait()
    assert syncer.is_success


def served(uri):
    return uri in [u for u, _ in cflib.crtp.scan_interfaces()]


def test_eeprom_config_block_read_write_persists(radio, tmp_path):
    """The config block holds the URI's radio settings with a valid checksum; a write is read back
    after a reconnect and after a reboot (the EEPROM is non-volatile). The radio boots with it:
    until the reboot the drone answers on its old channel, after it on the new one only."""
    with connect(tmp_path) as scf:
        eeprom = updated(one(scf.cf, MemoryElement.TYPE_I2C))
        assert eeprom.valid
        assert eeprom.elements["version"] == 1
        assert eeprom.elements["radio_channel"] == 42
        assert eeprom.elements["radio_speed"] == 1
        assert eeprom.elements["radio_address"] == 0xE7E7E7E7A3
        write_config(scf, radio_channel=99, pitch_trim=1.5)
    new_uri = "radio://0/99/1M/E7E7E7E7A3"
    for uri in (URI, new_uri):
        if uri == new_uri:
            radio.reboot(URI)
        assert served(uri) and not served(new_uri if uri == URI else URI)
        with SyncCrazyflie(uri, cf=Crazyflie(rw_cache=str(tmp_path))) as scf:
            eeprom = updated(one(scf.cf, MemoryElement.TYPE_I2C))
            assert eeprom.valid
            assert eeprom.elements["radio_channel"] == 99
            assert eeprom.elements["pitch_trim"] == pytest.approx(1.5)
            assert eeprom.elements["radio_address"] == 0xE7E7E7E7A3
            assert raw_read(scf.cf, eeprom, 0x1FFF - 4, 8) is None      # past the end: EIO
    assert radio.uris() == [new_uri]


@pytest.fixture
def sim():
    """A lockstep radio: firmware time advances only in step(), so a boot (power.BOOT_S) is timed
    on simulated time, however loaded the machine. cflib's requests are answered as they arrive
    (the twin handles an uplink at once), so connecting needs no step."""
    r = MockRadio(seed=3, lockstep=True)
    r.add_drone(URI)
    r.install()
    yield r
    r.close()


def test_power_switch_cycle_boots_the_radio_on_its_new_address(sim, tmp_path):
    """cflib's PowerSwitch (the nRF's power commands over the link): with the STM powered down
    the drone answers no CRTP request; powering it up reboots it after the firmware's boot time
    (power.BOOT_S of simulated time from SYSON, not before), and it then answers on the address
    and speed its EEPROM now holds, no longer on the old URI."""
    new_uri = "radio://0/42/2M/E7E7E7E7B4"
    with connect(tmp_path) as scf:
        write_config(scf, radio_speed=2, radio_address=0xE7E7E7E7B4)
    switch = PowerSwitch(URI)
    switch.stm_power_down()
    switch.close()
    link = cflib.crtp.get_link_driver(URI)            # a raw link: one param read, by hand
    try:
        link.send_packet(CRTPPacket(0x2D, bytes([0, 0])))
        for _ in range(30):                           # 0.3 s of firmware time for an answer
            sim.step()
        assert link.receive_packet(0.3) is None, "a powered-down STM answered a param read"
    finally:
        link.close()
    switch = PowerSwitch(URI)                         # one link per drone: a new switch
    t_on = sim.now()
    switch.stm_power_up()                             # SYSON, handled (and echoed) at t_on
    switch.close()
    while not served(new_uri) and sim.now() < t_on + 5.0:     # 5 s of firmware time at most
        sim.step()
    assert served(new_uri) and not served(URI)
    # on its new URI at the boot's own time, to the tick (a step runs what falls due within it)
    assert abs(sim.now() - (t_on + BOOT_S)) < sim.tick_s, (sim.now() - t_on, BOOT_S)
    with SyncCrazyflie(new_uri, cf=Crazyflie(rw_cache=str(tmp_path))) as scf:
        eeprom = updated(one(scf.cf, MemoryElement.TYPE_I2C))
        assert (eeprom.elements["radio_speed"], eeprom.elements["radio_address"]) == (2, 0xE7E7E7E7B4)
        assert scf.cf.param.get_value("cpu.id2") == str(0xE7E7E7B4)     # the new address's low word


def test_client_on_the_old_address_loses_its_link_at_reboot(radio, tmp_path):
    lost = threading.Event()
    with connect(tmp_path) as scf:
        write_config(scf, radio_channel=7)
    scf = connect(tmp_path)
    scf.open_link()
    try:
        scf.cf.connection_lost.add_callback(lambda *_: lost.set())
        radio.reboot(URI)
        assert lost.wait(5.0), "the client on the old channel kept its link"
    finally:
        scf.close_link()
    assert radio.uris() == ["radio://0/7/1M/E7E7E7E7A3"]


def test_onewire_memory_is_the_lighthouse_deck(radio, tmp_path):
    with connect(tmp_path) as scf:
        ow = scf.cf.mem.ow_search(pid=0x10)
        assert ow is not None and ow.valid
        assert (ow.vid, ow.pid) == (0xBC, 0x10)
        assert ow.elements["Board name"] == "bcLighthouse4"
        assert ow.elements["Board revision"]
        assert len(ow.addr) == 16


def test_memory_tester_and_deck_memory(radio, tmp_path):
    with connect(tmp_path) as scf:
        tester = one(scf.cf, MemoryElement.TYPE_MEMORY_TESTER)
        done = threading.Event()
        tester.read_data(0x1F0, 40, lambda _m: done.set())
        assert done.wait(5.0) and tester.readValidationSuccess
        assert raw_read(scf.cf, tester, 0x1F0, 24) == bytes(range(0xF0, 0x100)) + bytes(range(8))
        decks = SyncDeckMemoryManager(one(scf.cf, MemoryElement.TYPE_DECK_MEMORY)).query_decks()
        (deck,) = decks.values()
        assert deck.name == "bcLighthouse4"
        assert deck.is_valid and deck.is_started
        assert not (deck.supports_read or deck.supports_write or deck.supports_fw_upgrade)


def test_trajectory_memory_survives_reconnect_not_reboot(radio, tmp_path):
    data = bytes(range(200))
    with connect(tmp_path) as scf:
        traj = one(scf.cf, MemoryElement.TYPE_TRAJ)
        syncer = Syncer()
        scf.cf.mem.mem_write_cb.add_callback(lambda m, a: syncer.success_cb(m, a))
        scf.cf.mem.write(traj, 1000, data)
        syncer.wait()
        assert raw_read(scf.cf, traj, 4096 - 10, 11) is None
    with connect(tmp_path) as scf:
        traj = one(scf.cf, MemoryElement.TYPE_TRAJ)
        assert raw_read(scf.cf, traj, 1000, 24) == data[:24]
    radio.reboot(URI)
    with connect(tmp_path) as scf:
        assert raw_read(scf.cf, one(scf.cf, MemoryElement.TYPE_TRAJ), 1000, 24) == bytes(24)


def _geometry(x):
    g = LighthouseBsGeometry()
    g.origin = [x, 1.0, 2.5]
    g.rotation_matrix = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    g.valid = True
    return g


def _calibration(uid):
    c = LighthouseBsCalibration()
    c.sweeps[0].phase, c.sweeps[1].tilt = 0.25, -0.125
    c.uid = uid
    c.valid = True
    return c


def persist(cf, geo, calib):
    done, out = threading.Event(), []

    def on_packet(pk):
        if pk.type == cf.loc.LH_PERSIST_DATA:
            out.append(pk.data)
            done.set()

    cf.loc.receivedLocationPacket.add_callback(on_packet)
    cf.loc.send_lh_persist_data_packet(list(geo), list(calib))
    assert done.wait(5.0), "no answer to LH_PERSIST_DATA"
    return bool(out[0])


def test_lighthouse_geometry_and_calibration(radio, tmp_path):
    """Set-up drone: two base stations stored. A write is read back after a reconnect; a reboot
    brings back what was persisted, and LH_PERSIST_DATA persists the written data."""
    with connect(tmp_path) as scf:
        lh = LighthouseMemHelper(scf.cf)
        geos, calibs = lh_read(lh.read_all_geos), lh_read(lh.read_all_calibs)
        assert sorted(geos) == sorted(calibs) == [0, 1, 2, 3]          # 4 base stations supported
        assert [geos[k].valid for k in range(4)] == [True, True, False, False]
        assert [calibs[k].valid for k in range(4)] == [True, True, False, False]
        assert lh_write(lh.write_geos, {0: _geometry(-1.5), 2: _geometry(3.0)})
        assert lh_write(lh.write_calibs, {2: _calibration(0xABCD1234)})
        assert not lh_write(lh.write_geos, {5: _geometry(1.0)})           # no 6th base station
        lc = LogConfig("lh", 100)
        lc.add_variable("lighthouse.bsGeoVal")
        lc.add_variable("lighthouse.bsCalVal")
        with SyncLogger(scf, lc) as logger:
            _, data, _ = next(iter(logger))
        assert (data["lighthouse.bsGeoVal"], data["lighthouse.bsCalVal"]) == (0b0111, 0b0111)

    def check(expect_written):
        with connect(tmp_path) as scf:
            lh = LighthouseMemHelper(scf.cf)
            geos, calibs = lh_read(lh.read_all_geos), lh_read(lh.read_all_calibs)
            assert geos[2].valid is expect_written
            assert calibs[2].valid is expect_written
            if expect_written:
                assert geos[0].origin == pytest.approx([-1.5, 1.0, 2.5])
                assert geos[2].origin == pytest.approx([3.0, 1.0, 2.5])
                assert geos[2].rotation_matrix[0] == pytest.approx([0.0, -1.0, 0.0])
                assert calibs[2].uid == 0xABCD1234
                assert calibs[2].sweeps[0].phase == pytest.approx(0.25)
            else:
                assert geos[0].origin != pytest.approx([-1.5, 1.0, 2.5])
            return scf.cf, lh

    check(True)                        # reconnect: RAM kept
    radio.reboot(URI)
    check(False)                       # reboot: only storage, nothing was persisted
    with connect(tmp_path) as scf:
        lh = LighthouseMemHelper(scf.cf)
        assert lh_write(lh.write_geos, {0: _geometry(-1.5), 2: _geometry(3.0)})
        assert lh_write(lh.write_calibs, {2: _calibration(0xABCD1234)})
        assert persist(scf.cf, [0, 2], [2])
    radio.reboot(URI)
    check(True)
