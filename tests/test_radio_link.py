"""Link loss as a Crazyradio's driver sees it: a drone whose radio is off acks nothing."""

from __future__ import annotations

from crazyflock.radio import MockRadio
from crazyflock.radio.crtp import P_LINK, header

URI = "radio://0/80/2M/E7E7E7E701"


def _radio():
    r = MockRadio(seed=0, lockstep=True)
    r.add_drone(URI)
    return r


def _wait(radio, cond, seconds=1.0):
    for _ in range(int(seconds / radio.tick_s)):
        radio.step()
        radio.wait_quiet(1.0)
        if cond():
            return True
    return False


def test_powering_the_platform_off_loses_the_link_and_the_scan():
    """nRF ALLOFF (cflib PowerSwitch.platform_power_down): the ack comes back, then nothing: the
    client gets 'Too many packets lost', a scan no longer finds the drone, and a new connect
    fails the same way instead of hanging (red before: the link stayed up, silent)."""
    radio = _radio()
    try:
        errors, got = [], []
        link = radio.open_link(radio.drones[0], lambda h, d: got.append((h, d)), errors.append)
        link.send(header(P_LINK, 3), bytes([0xFE, 0x01]))
        assert (0xFF, bytes([0xFE, 0x01])) in got                  # the nRF's ack of the command
        assert _wait(radio, lambda: errors == ["Too many packets lost"])
        assert radio.transport.scan() == []
        late = []
        radio.open_link(radio.drones[0], lambda h, d: None, late.append)
        assert _wait(radio, lambda: late == ["Too many packets lost"])
        radio.reboot(URI)                                           # the power button
        assert radio.transport.scan() == [URI]
    finally:
        radio.close()


def test_stm_power_down_keeps_the_link():
    """SYSOFF: the STM stops, the nRF still acks: no link loss, the scan still finds it."""
    radio = _radio()
    try:
        errors = []
        link = radio.open_link(radio.drones[0], lambda h, d: None, errors.append)
        link.send(header(P_LINK, 3), bytes([0xFE, 0x02]))
        assert not _wait(radio, lambda: errors, 0.5)
        assert radio.transport.scan() == [URI]
    finally:
        radio.close()


# ------------------------------------------------------------------ airtime (docs/radio.md)
from crazyflock.radio.transport import CRAZYRADIO_TPS  # noqa: E402
from crazyflock.station.config import DryRun, Safety  # noqa: E402
from crazyflock.station.link import STATUS_PERIOD_MS, radio_budget  # noqa: E402

SETPOINT = header(3, 0)      # legacy commander setpoint (roll, pitch, yaw, thrust: zero)
LOG_DATA = header(5, 2)      # a log block's data
STATUS_EVERY = int(round(STATUS_PERIOD_MS / 10))    # in 10 ms ticks


def _fly_stream(n: int, tps: float, rate_hz: float = 100.0, seconds: float = 2.0, radios: int = 1,
                drain_s: float = 0.0):
    """The station's stream on n drones of Crazyradio 0 under an airtime of `tps`: a setpoint up
    and the state block down each tick, the status block every STATUS_PERIOD_MS (drone i on
    Crazyradio i % radios), then `drain_s` of quiet ticks (what waited in a queue arrives).
    Returns, per drone, (setpoints the firmware got, log packets the client got, last link
    statistics), the setpoints and log packets sent to each, and the airtime's counters."""
    assert rate_hz == 100.0             # one tick of the twin (10 ms) per control period
    radio = MockRadio(seed=0, lockstep=True)
    try:
        uris = [f"radio://{i % radios}/80/2M/E7E7E7E7{i:02X}" for i in range(n)]
        for i, u in enumerate(uris):
            radio.add_drone(u, position=(i * 0.5, 0.0))
        radio.transport.set_airtime(tps, radio.tick_s)
        got = [[] for _ in range(n)]
        stats = [[] for _ in range(n)]
        links = [radio.open_link(d, lambda h, p, g=g: g.append(h), None, s.append)
                 for d, g, s in zip(radio.drones, got, stats)]
        rx0 = [d.rx_total for d in radio.drones]
        ticks = int(seconds / radio.tick_s)
        down = 0
        for k in range(ticks):
            radio.step()
            with radio.transport.lock:           # what the firmware's log task sends this tick
                for d in radio.drones:
                    radio.transport.downlink(d, LOG_DATA, bytes(8))
                    if k % STATUS_EVERY == 0:
                        radio.transport.downlink(d, LOG_DATA, bytes(8))
            down += 1 + (k % STATUS_EVERY == 0)
            for ln in links:                     # the station's answer: one setpoint each
                ln.send(SETPOINT, bytes(14))
        last = [s[-1] if s else None for s in stats]
        for _ in range(1 + int(round(drain_s / radio.tick_s))):
            radio.step()                         # the last setpoints reach the firmware
        up = [d.rx_total - r for d, r in zip(radio.drones, rx0)]
        logs = [sum(1 for h in g if h == LOG_DATA) for g in got]
        return up, logs, last, ticks, down, radio.transport.airtime
    finally:
        radio.close()


def _misses(n, tps, radios=1, drain_s=3.0):
    """(packets never delivered, packets that waited for airtime, the last link statistics)."""
    up, logs, stats, sent_up, sent_down, air = _fly_stream(n, tps, radios=radios, drain_s=drain_s)
    missed = sum(sent_up - u for u in up) + sum(sent_down - g for g in logs)
    assert sum(air.refused) == missed      # every miss is one the airtime model counted
    return missed, air.late_down, stats


def test_the_station_radio_budget_agrees_with_the_airtime_model():
    """The station warns when a Crazyradio's plan (radio_budget: max(up, down) transactions per
    drone) passes its limit; the twin's airtime model, at that limit, falls behind exactly then:
    the largest plan within the limit delivers every packet on time, one drone more makes every
    link's log data wait in the firmware's TX queue (late, not yet lost: 2 s of 10 % over budget
    does not fill its 200 packets), at the station's default limit, which is the documented
    Crazyradio figure the dry run flies at by default (500: 4 drones at 100 Hz fit, 5 do not), and
    at a faster dongle's 800 (red without the model: nothing is ever late)."""
    assert Safety().radio_max_packets_per_s == DryRun().crazyradio_tps == CRAZYRADIO_TPS == 500.0
    per_drone = radio_budget(["radio://0/80/2M/E7E7E7E701"], 100.0)[0]["packets_per_s"]
    for limit in (Safety().radio_max_packets_per_s, 800.0):
        fit = int(limit // per_drone)
        uris = [f"radio://0/80/2M/E7E7E7E7{i:02X}" for i in range(fit + 1)]
        assert radio_budget(uris[:fit], 100.0)[0]["packets_per_s"] <= limit
        assert radio_budget(uris, 100.0)[0]["packets_per_s"] > limit        # the station warns
        missed, late, stats = _misses(fit, limit)
        assert missed == 0 and late == 0, (limit, fit)
        assert all(s["link_quality"] == 100.0 for s in stats)
        missed, late, stats = _misses(fit + 1, limit)
        assert missed == 0 and late > 0, (limit, fit + 1)
        assert all(0.0 < s["uplink_congestion"] <= 1.0 for s in stats)


def test_a_downlink_over_budget_for_long_is_lost_once_the_firmware_queue_is_full(monkeypatch):
    """The firmware's TX queue (crtp.c, 200 packets) holds what the radio has no transaction for;
    a plan over budget for long enough fills it, and then log packets are dropped (log.c's
    crtpSendPacket does not wait), counted: with a 10-packet queue, 5 drones at 500/s lose some
    within 2 s, every loss one the model counted, every setpoint delivered."""
    from crazyflock.radio import airtime

    monkeypatch.setattr(airtime, "FIRMWARE_TX_QUEUE", 10)
    up, logs, _, sent_up, sent_down, air = _fly_stream(5, 500.0, drain_s=1.0)
    assert all(u == sent_up for u in up)
    assert air.refused[1] > 0 and air.refused[0] == 0
    assert sum(sent_down - g for g in logs) == air.refused[1]


def test_airtime_is_per_crazyradio_and_deterministic():
    """Off unless set (nothing missed however many drones share a radio); a plan over one
    radio's budget fits on two; the same run twice misses the same packets (lockstep)."""
    assert _misses(12, None)[:2] == (0, 0)
    assert _misses(8, 500.0, radios=2)[:2] == (0, 0)
    a, b = _fly_stream(5, 500.0), _fly_stream(5, 500.0)
    assert a[:2] == b[:2] and a[5].late_down == b[5].late_down > 0
    assert sum(a[1]) < a[4] * 5                         # some still wait in the queue at the end
    assert all(u == a[3] for u in a[0])                 # every setpoint arrived


def test_a_burst_of_commands_past_the_share_is_late_not_lost():
    """cflib's RadioDriver.send_packet blocks while its one-packet out queue is full, so on a
    Crazyradio a burst of commands (a land re-sent behind a position setpoint, then two
    notify_setpoint_stop: five packets in one tick, as the station's landing sends them) waits
    for airtime, it is not dropped: every one reaches the firmware, counted late, and the airtime
    it owes is paid by the link's next log packets (late: they wait in the firmware's TX queue,
    counted, and arrive). Red before: the last packets
    of every burst were refused, the same ones each time, and no landing of three drones on a
    dongle at 500/s was ever confirmed."""
    radio = MockRadio(seed=0, lockstep=True)
    try:
        uris = [f"radio://0/80/2M/E7E7E7E7{i:02X}" for i in range(3)]
        for i, u in enumerate(uris):
            radio.add_drone(u, position=(i * 0.5, 0.0))
        radio.transport.set_airtime(CRAZYRADIO_TPS, radio.tick_s)
        got = [[] for _ in uris]
        links = [radio.open_link(d, lambda h, p, g=g: g.append(h)) for d, g in zip(radio.drones, got)]
        HL = header(8, 0)
        for _ in range(20):                      # a quiet link: its credit saved up
            radio.step()
        rx0 = [d.rx_total for d in radio.drones]
        for ln in links:                         # one tick's burst per drone
            for h in (SETPOINT, HL, HL, header(7, 1), header(7, 1)):
                ln.send(h, bytes(14 if h == SETPOINT else 8))
        radio.step()
        for _ in range(3):                       # the state block of the next ticks
            with radio.transport.lock:
                for d in radio.drones:
                    radio.transport.downlink(d, LOG_DATA, bytes(8))
            radio.step()
        air = radio.transport.airtime
        assert [d.rx_total - r for d, r in zip(radio.drones, rx0)] == [5, 5, 5]
        assert air.late == sum(ln.air.late_up for ln in links) > 0
        assert air.refused == [0, 0] and air.late_down > 0          # the downlink paid: late
        for _ in range(20):
            radio.step()
        assert sum(g.count(LOG_DATA) for g in got) == 9             # and it all arrived
    finally:
        radio.close()


# ------------------------------------------------------------------ power cycles (radio/power.py)
from crazyflock.radio import power as PW  # noqa: E402

NRF = header(P_LINK, 3)
ECHO = header(P_LINK, 0)


def _echo_after(radio, link_got, seconds):
    """Simulated seconds until the drone answers an echo sent every tick (None: not within)."""
    t0 = radio.now()
    for _ in range(int(round(seconds / radio.tick_s))):
        radio.drones[0].link.send(ECHO, b"\x2f")
        radio.step()
        radio.wait_quiet(1.0)
        if (ECHO, b"\x2f") in link_got:
            return radio.now() - t0
    return None


def test_syson_boots_in_the_firmware_time_and_queues_the_boot_log_first():
    """SYSOFF then SYSON: the nRF keeps acking but nobody answers until the nRF's power-up steps
    and the STM's init are over (power.BOOT_S, red before: answered at once); the first client
    packet after the boot gets the boot log first, then its echo (crtp.c's FIFO TX queue)."""
    radio = _radio()
    try:
        errors, got = [], []
        link = radio.open_link(radio.drones[0], lambda h, d: got.append((h, bytes(d))), errors.append)
        link.send(NRF, bytes([0xFE, PW.PWR_SYSOFF]))
        link.send(NRF, bytes([0xFE, PW.PWR_SYSON]))
        got.clear()
        took = _echo_after(radio, got, 2.0)
        assert took is not None and PW.BOOT_S - radio.tick_s <= took <= PW.BOOT_S + 2 * radio.tick_s
        first_echo = got.index((ECHO, b"\x2f"))
        console = [d for h, d in got[:first_echo] if h == header(0, 0)]
        assert console and console[0].startswith(b"SYS: ----")        # the boot log, ahead of it
        assert errors == []                                              # the nRF acked throughout
    finally:
        radio.close()


def test_reset_to_firmware_loses_the_link_for_the_boot_and_comes_back():
    """RESET_INIT (answered with the nRF's device address, as cflib's cloader reads it), then
    RESET to firmware: after the nRF's 100 ms the radio is closed through the boot, the client
    gets 'Too many packets lost', and after the boot a new link is answered."""
    radio = _radio()
    try:
        errors, got = [], []
        link = radio.open_link(radio.drones[0], lambda h, d: got.append((h, bytes(d))), errors.append)
        link.send(NRF, bytes([0xFE, PW.PWR_RESET_INIT]))
        assert got[-1] == (0xFF, bytes([0xFE, 0xFF]) + PW.device_address(URI))
        link.send(NRF, bytes([0xFE, PW.PWR_RESET, 0x01]))
        assert _wait(radio, lambda: errors == ["Too many packets lost"], 0.5)
        assert radio.transport.scan() == []                              # the radio is closed
        assert _wait(radio, lambda: radio.transport.scan() == [URI], 1.5)
        back = PW.NRF_RESET_DELAY_S + PW.BOOT_S
        assert back - 0.02 <= radio.now() <= back + 0.3
        got.clear()
        radio.open_link(radio.drones[0], lambda h, d: got.append((h, bytes(d))))
        assert _echo_after(radio, got, 0.1) is not None
    finally:
        radio.close()


def test_reset_to_bootloader_leaves_the_uri_silent_until_the_power_button():
    """RESET to the bootloader: the drone leaves its firmware URI (the nRF's bootloader listens
    elsewhere; the twin has none): link lost, no scan answer, for good; RESET without RESET_INIT
    is ignored, as handleBootloaderCmd does."""
    radio = _radio()
    try:
        errors = []
        link = radio.open_link(radio.drones[0], lambda h, d: None, errors.append)
        link.send(NRF, bytes([0xFE, PW.PWR_RESET, 0x00]))               # not armed: ignored
        assert not _wait(radio, lambda: errors, 0.3)
        link.send(NRF, bytes([0xFE, PW.PWR_RESET_INIT]))
        link.send(NRF, bytes([0xFE, PW.PWR_RESET, 0x00]))
        assert _wait(radio, lambda: errors == ["Too many packets lost"], 0.5)
        assert not _wait(radio, lambda: radio.transport.scan(), 3.0)
        radio.reboot(URI)
        assert radio.transport.scan() == [URI]
    finally:
        radio.close()


def test_a_second_clients_power_cycle_shows_on_the_first_as_a_lost_link():
    """A second client's PowerSwitch opens its own link to the drone the first holds: the first
    is told 'Too many packets lost' (not silent) and the drone reboots under the second."""
    radio = _radio()
    try:
        errors = []
        radio.open_link(radio.drones[0], lambda h, d: None, errors.append)
        second = radio.open_link(radio.drones[0], lambda h, d: None)
        second.send(NRF, bytes([0xFE, PW.PWR_SYSOFF]))
        assert _wait(radio, lambda: errors == ["Too many packets lost"], 0.3)
        assert radio.true_state(URI)["motors_on"] is False
    finally:
        radio.close()
