"""The cflib side of a flight: parallel links with cached TOCs, log blocks -> latest states, counters.

Only cflib's public API: `SyncCrazyflie` from `CachedCfFactory` (one thread per drone, each step
with a timeout and a stop check, so a drone that never answers cannot hang the ground station --
cflib's `Swarm.parallel_safe` joins without a timeout), `LogConfig` callbacks, `Param`,
`Commander`, `HighLevelCommander`, `Supervisor`, `link_statistics`, `packet_sent`,
`connection_lost`. In a dry run the mock radio is installed as a CRTP driver before this runs;
nothing here knows.

States land in `states.LatestStates` (preallocated arrays written from cflib's incoming-packet
threads, one row per drone, under one lock); the flight loop copies a snapshot each tick.
"""

from __future__ import annotations

import os
import re
import threading
import time
from pathlib import Path

import numpy as np

from crazyflock.station.states import (  # noqa: F401 -- the log blocks' variables, Snapshot re-exported
    MOTORS,
    STATE_SUPERVISOR,
    STATE_VARS,
    STATUS_OPTIONAL,
    STATUS_REQUIRED,
    LatestStates,
    Snapshot,
)

STATUS_PERIOD_MS = 100
# the round trip: an echo on the link port (15, channel 0: the firmware sends it straight back,
# as it does cflib's latency ping, whose payload starts with 0x00) every PROBE_S to each drone;
# half the least round trip of the last PROBE_WINDOW answers is the one-way delay a state's age
# includes (the downlink alone cannot show a constant delay: it shifts every stamp alike)
PROBE_S = 0.2
PROBE_WINDOW = 16
# the limit is also checked on half the least of the last PROBE_RECENT round trips
# (safety.link_delay): the window's least needs PROBE_WINDOW answers (3.2 s) to see a link that
# slowed down, and the flocks breach the separation limit 0.7-1.2 s after 60-100 ms of latency
# starts; two answers see it 0.2-0.4 s + a round trip after (docs/hardware.md, "link delay").
# Answers only: a lost echo is not a late one (loss lands nothing here), nor does one late answer
PROBE_RECENT = 2
PROBE_MAGIC = 0xCF
PROBE_BYTES = 9          # as cflib's ping ('<Bd'): its own echo handler unpacks every answer
RADIO_URI = re.compile(r"^radio://(\d+)/(\d+)/")


def toc_cache_dir() -> Path:
    """Where cflib's TOC cache lives (the second connect to a drone skips the TOC download)."""
    base = os.environ.get("CRAZYFLOCK_TOC_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "crazyflock", "toc")
    Path(base).mkdir(parents=True, exist_ok=True)
    return Path(base)


class SwarmLink:
    """Opens every drone's link in parallel and keeps their latest log-block states."""

    def __init__(self, uris: list[str], rate_hz: float, events, stop=lambda: False, clock=None,
                 labels=None):
        from cflib.crazyflie.swarm import CachedCfFactory

        from crazyflock.station.clock import RealClock

        self.uris = list(uris)
        self.labels = list(labels) if labels is not None else self.uris   # names in messages
        self.stop = stop                       # callable: True when the operator interrupts
        self.clock = clock if clock is not None else RealClock()
        self._now = self.clock.now             # state ages and receive times: the flight's clock
        self.n = len(uris)
        self.idx = {u: i for i, u in enumerate(uris)}
        self.rate_hz = rate_hz
        self.events = events                   # callable(text, level)
        factory = CachedCfFactory(rw_cache=str(toc_cache_dir()))
        self.scf = {u: factory.construct(u) for u in self.uris}
        n = self.n
        self.states = LatestStates(n, self._now)       # written by cflib's threads, one lock
        self.lost_msg = [""] * n
        self.packets_sent = np.zeros(n, dtype=np.int64)
        self.packets_received = np.zeros(n, dtype=np.int64)
        self.state_missed = self.states.state_missed      # gaps in the firmware's log timestamps
        self.opened = np.zeros(n, dtype=bool)
        self._log_configs = []
        self.rtt = RoundTrip(n, self._send_echo, stamp_on_read=self.clock.lockstep)

    # ------------------------------------------------------------------ parallel helpers
    def parallel(self, fn, uris=None, timeout: float = 30.0) -> dict[str, BaseException]:
        """Run fn(scf, i) for every drone, one daemon thread each; return {uri: exception}.

        A drone still busy after `timeout` s gets a TimeoutError; an operator stop makes every
        unfinished drone report KeyboardInterrupt at once (the main thread never blocks long).
        """
        errors: dict[str, BaseException] = {}
        targets = [u for u in self.uris if uris is None or u in uris]

        def wrap(uri):
            try:
                fn(self.scf[uri], self.idx[uri])
            except BaseException as exc:  # noqa: BLE001 -- reported per drone
                errors[uri] = exc

        threads = {u: threading.Thread(target=wrap, args=(u,), daemon=True,
                                       name=f"cf-{u[-2:]}") for u in targets}
        for th in threads.values():
            th.start()
        end = time.monotonic() + timeout
        for uri, th in threads.items():
            while th.is_alive():
                th.join(0.05)
                if self.stop():
                    for u, t in threads.items():
                        if t.is_alive() and u not in errors:
                            errors[u] = KeyboardInterrupt("interrupted")
                    return dict(errors)
                if time.monotonic() > end and th.is_alive():
                    errors.setdefault(uri, TimeoutError(f"no answer within {timeout:g} s"))
                    break
        return dict(errors)

    # ------------------------------------------------------------------ connect
    def open(self, timeout: float = 30.0) -> dict[str, BaseException]:
        """Connect every drone. The packet counters then restart: they count the flight's
        traffic, not the TOC download (whose size depends on the TOC cache). On a lockstep clock
        cflib's latency ping, paced by wall time, is left out of them."""
        skip = 0x0F if self.clock.lockstep else -1        # CRTP port 15: link control (ping)

        def one(scf, i):
            cf = scf.cf
            cf.packet_sent.add_callback(
                lambda pk, i=i: pk.port != skip and self._count(self.packets_sent, i))
            cf.packet_received.add_callback(
                lambda pk, i=i: pk.port != skip and self._count(self.packets_received, i))
            cf.connection_lost.add_callback(lambda uri, msg, i=i: self._on_lost(i, msg))
            cf.add_header_callback(lambda pk, i=i: self.rtt.answer(i, pk.data, self._now()), 0x0F, 0)
            cf.link_statistics.link_quality_updated.add_callback(
                lambda q, i=i: self._set(self.states.lq, i, q))
            scf.open_link()
            self.opened[i] = True
            while not scf.is_params_updated():
                time.sleep(0.01)
            cf.link_statistics.latency.stop()   # see radio_budget: cflib's ping, unused here

        errors = self.parallel(one, timeout=timeout)
        self.packets_sent[:] = 0
        self.packets_received[:] = 0
        for uri, exc in errors.items():
            if isinstance(exc, TimeoutError):
                errors[uri] = TimeoutError(
                    f"connection (TOC download / parameter values) not finished within "
                    f"{timeout:g} s: drone on and in range? right channel and address?")
        return errors

    def close(self) -> None:
        for lc in self._log_configs:
            try:
                lc.stop()
            except Exception:  # noqa: BLE001 -- the link may be gone
                pass
        self._log_configs = []
        for uri in self.uris:
            try:
                if self.scf[uri].is_link_open():
                    self.scf[uri].close_link()
                else:                      # a connect that never finished: stop its link
                    self.scf[uri].cf.close_link()
            except Exception:  # noqa: BLE001
                pass

    def _count(self, arr, i):
        arr[i] += 1

    def _set(self, arr, i, v):
        arr[i] = v

    def _on_lost(self, i, msg):
        self.states.mark_lost(i)
        self.lost_msg[i] = str(msg).splitlines()[0] if msg else "connection lost"
        self.events(f"{self.labels[i]} ({self.uris[i]}): link lost ({self.lost_msg[i]})", "error")

    # ------------------------------------------------------------------ log blocks
    def start_logging(self) -> dict[str, BaseException]:
        from cflib.crazyflie.log import LogConfig

        period = int(round(1000.0 / self.rate_hz))

        def one(scf, i):
            cf = scf.cf
            names = {f"{el.group}.{el.name}" for g in cf.log.toc.toc.values() for el in g.values()}
            missing = [v for v in STATE_VARS + STATUS_REQUIRED if v not in names]
            if missing:
                raise KeyError(f"log variables not in this drone's firmware TOC: {', '.join(missing)}")
            st = LogConfig(name="flock_state", period_in_ms=period)
            for v in STATE_VARS:
                st.add_variable(v, "float")
            sup_in_state = STATE_SUPERVISOR in names
            if sup_in_state:
                st.add_variable(STATE_SUPERVISOR)
            status = LogConfig(name="flock_status", period_in_ms=STATUS_PERIOD_MS)
            for v in STATUS_REQUIRED + [v for v in STATUS_OPTIONAL if v in names
                                        and not (sup_in_state and v == STATE_SUPERVISOR)]:
                status.add_variable(v)
            st.data_received_cb.add_callback(
                lambda ts, d, lc, i=i: self.states.on_state(i, ts, d, period))
            status.data_received_cb.add_callback(lambda ts, d, lc, i=i: self.states.on_status(i, d))
            for lc in (st, status):
                cf.log.add_config(lc)
                if not lc.valid:
                    raise ValueError(f"log block {lc.name} rejected by cflib")
                lc.start()
                self._log_configs.append(lc)

        return self.parallel(one, timeout=10.0)

    def _send_echo(self, i: int, payload: bytes) -> None:
        from cflib.crtp.crtpstack import CRTPPacket

        pk = CRTPPacket()
        pk.set_header(0x0F, 0)
        pk.data = payload
        self.scf[self.uris[i]].cf.send_packet(pk)

    def snapshot(self) -> Snapshot:
        """The latest states (`states.LatestStates.snapshot`: each age since the drone stamped
        it, the measured one-way delay included). Taking one also sends the round-trip probes
        that are due (every reader keeps that estimate fresh)."""
        now = self._now()
        self.rtt.probe(now, self.opened & ~self.states.lost)
        return self.states.snapshot(now, self.rtt.one_way(), self.rtt.recent())

    def supervisor_bits(self, i: int, tries: int = 5) -> int:
        """The supervisor state bitfield: asked over the supervisor port (CRTP protocol >= 12),
        else the logged supervisor.info (same bit layout). -1 when neither answers."""
        cf = self.scf[self.uris[i]].cf
        if cf.platform.get_protocol_version() >= 12:
            for _ in range(tries):
                bits = cf.supervisor.read_bitfield()
                if bits:           # 0 is cflib's "no answer" (a drone always sets some bit)
                    return int(bits)
                time.sleep(0.12)   # past cflib's 0.1 s bitfield cache
            return -1
        return self.states.supervisor([i])[0]

    def supervisor_states(self, idx, fresh: bool = False) -> list[int]:
        """Supervisor bitfields of drones idx (asked in parallel; -1: no answer). fresh on a
        lockstep clock: the logged supervisor.info, as cflib's 0.1 s bitfield cache counts wall
        time, which a lockstep flight does not have."""
        idx = [int(i) for i in idx]
        if fresh and self.clock.lockstep:
            logged = self.states.supervisor(idx)
            if min(logged, default=0) >= 0:
                return logged
        out: dict[int, int] = {}
        self.parallel(lambda scf, i: out.__setitem__(i, self.supervisor_bits(i, tries=1)),
                      uris=[self.uris[i] for i in idx], timeout=2.0)
        return [out.get(i, -1) for i in idx]


class RoundTrip:
    """NTP-like, per drone: echoes sent every PROBE_S (the station's clock), each answer's round
    trip; one_way() is half the least of the last PROBE_WINDOW (0 until one answers), recent() half
    the least of the last PROBE_RECENT (a link that slows down shows there within PROBE_RECENT
    probes, not PROBE_WINDOW; the same figure until PROBE_RECENT have answered). It assumes
    the delay is the same both ways (the twin's latency fault is; a radio's need not be: an
    asymmetry cannot be seen from the ground). Answers are counted at the next probe() (the
    reader); `stamp_on_read` (lockstep) stamps them then too, not when cflib's thread got them:
    within a simulated tick that moment is a race with the tick, so the same seed would measure
    different delays."""

    def __init__(self, n: int, send, stamp_on_read: bool = False):
        self.send = send                       # send(i, payload)
        self.stamp_on_read = stamp_on_read
        self._arrived: list[tuple[int, bytes, float]] = []
        self._lock = threading.Lock()
        self._seq = 0
        self._sent: dict[int, tuple[int, float]] = {}   # seq -> (drone, send time)
        self._next = -np.inf
        self._rtts = [[] for _ in range(n)]
        self._one_way = np.zeros(n)
        self._recent = np.zeros(n)

    def probe(self, now: float, live: np.ndarray) -> None:
        """Count the answers that came; send the echoes that are due."""
        self.collect(now)
        if now < self._next:
            return
        self._next = now + PROBE_S
        for i in np.flatnonzero(live):
            with self._lock:
                self._seq = (self._seq + 1) & 0xFFFFFFFF
                seq = self._seq
                self._sent[seq] = (int(i), now)
                for old in [k for k, (_, t) in self._sent.items() if t < now - 5.0]:
                    del self._sent[old]        # never answered (lost): forgotten after 5 s
            try:
                self.send(int(i), bytes([PROBE_MAGIC]) + seq.to_bytes(4, "little") + bytes(4))
            except Exception:  # noqa: BLE001 -- a link going down: its loss is reported elsewhere
                pass

    def answer(self, i: int, data: bytes, now: float) -> None:
        """An echo came back (cflib's thread): kept for the next probe()."""
        if len(data) == PROBE_BYTES and data[0] == PROBE_MAGIC:   # not cflib's ping (0x00...)
            with self._lock:
                self._arrived.append((int(i), bytes(data), now))

    def collect(self, now: float) -> None:
        """The answers that came since the last call, each with its round trip."""
        with self._lock:
            arrived, self._arrived = self._arrived, []
        for i, data, t in arrived:
            self._count(i, data, now if self.stamp_on_read else t)

    def _count(self, i: int, data: bytes, now: float) -> None:
        with self._lock:
            seq = int.from_bytes(data[1:5], "little")
            sent = self._sent.get(seq)
            if sent is None or sent[0] != i:
                return
            del self._sent[seq]
            win = self._rtts[i]
            win.append(now - sent[1])
            del win[:-PROBE_WINDOW]
            self._one_way[i] = min(win) / 2.0
            self._recent[i] = min(win[-PROBE_RECENT:]) / 2.0

    def one_way(self) -> np.ndarray:
        """(N,) s: the one-way delay each state's age includes."""
        with self._lock:
            return self._one_way.copy()

    def recent(self) -> np.ndarray:
        """(N,) s: the one-way delay of the last PROBE_RECENT answers (>= one_way())."""
        with self._lock:
            return self._recent.copy()

    def recent_ms(self) -> list[float]:
        return [round(float(x) * 1000.0, 1) for x in self.recent()]

    def one_way_ms(self) -> list[float]:
        return [round(float(x) * 1000.0, 1) for x in self.one_way()]


def radio_budget(uris: list[str], rate_hz: float) -> list[dict]:
    """Radio transactions per second per Crazyradio dongle.

    Each uplink packet (setpoint) is one radio transaction whose ACK can carry one downlink packet
    (log data); the driver sends empty polls when it has nothing to send. So a drone costs
    max(uplink, downlink) transactions per second: setpoints at the control rate up; the state block
    at the control rate and the 10 Hz status block down. cflib's 10 Hz latency ping is stopped once
    a link is open (`open`): the station does not use the latency, and each ping is a transaction
    each way and, in cflib, a thread wake-up and a percentile per answer.
    """
    per_drone = max(rate_hz, rate_hz + 1000.0 / STATUS_PERIOD_MS)
    radios: dict[str, dict] = {}
    for u in uris:
        m = RADIO_URI.match(u)
        if not m:
            continue
        r = radios.setdefault(m.group(1), {"radio": int(m.group(1)), "drones": 0, "channels": set()})
        r["drones"] += 1
        r["channels"].add(int(m.group(2)))
    out = []
    for r in radios.values():
        out.append({"radio": r["radio"], "drones": r["drones"], "channels": sorted(r["channels"]),
                    "packets_per_s": r["drones"] * per_drone})
    return sorted(out, key=lambda r: r["radio"])
