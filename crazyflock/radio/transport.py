"""The twin's radio links: who is connected to which drone, loss, latency, link statistics.

The cflib driver (`driver.MockDriver`) and the UDP SITL server (`udp.SitlServer`) talk only to a
`Transport`: `lookup` / `scan` find an endpoint (one drone's radio), `open_link` connects a client
to it, `Link.send` carries a packet up, and the drone's firmware answers through `downlink`. What
reaches the drone goes to the `receive(endpoint, header, data, t)` given at construction (the
mock radio's), under the shared lock. Faults (`FaultConfig`) act here: loss, latency and jitter
(`faultline.FaultLines`: one FIFO delay line each way), a dropped link reported as cflib's
Crazyradio driver reports one.
Airtime (`airtime.Airtime`, off unless `Transport.set_airtime`): the links of one Crazyradio
share its transactions per second (docs/radio.md, "Airtime"). What happens later in firmware time
runs on the delay line (`delay.DelayLine`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass

from crazyflock.radio import crtp
from crazyflock.radio.airtime import CRAZYRADIO_TPS, Airtime, LinkAir
from crazyflock.radio.delay import DelayLine
from crazyflock.radio.faultline import FaultLines
from crazyflock.radio.faults import FaultConfig
from crazyflock.radio.uri import address_of, dongle_of, normalize_uri

log = logging.getLogger(__name__)

LINK_LOST_AFTER_S = 0.15      # silence before the driver reports 'Too many packets lost'
STATS_PERIOD_S = 0.1
__all__ = ["CRAZYRADIO_TPS", "Endpoint", "Link", "Transport"]


@dataclass
class Endpoint:
    """One drone's radio: its address, faults, the client connected now and packet counters."""
    uri: str
    index: int
    faults: FaultConfig
    link: "Link | None" = None
    first_open: float | None = None
    connected: bool = False    # a client opened a link and it was not cut since (radio.isConnected)
    dropped: bool = False      # the link fault cut it for good
    nrf_off: bool = False      # whole platform off: nothing answers until a reboot (the button)
    rx: int = 0
    tx: int = 0
    rx_total: int = 0      # uplink packets the firmware handled
    tx_total: int = 0      # downlink packets it sent (before downlink loss)


class Link:
    """One client connection to one drone (in-process driver or a UDP peer)."""

    def __init__(self, transport, drone, deliver, on_error=None, on_stats=None, resends=True):
        self.transport, self.drone = transport, drone
        self.resends = resends            # the client resends unanswered requests (radio driver)
        self.deliver = deliver            # deliver(header:int, data:bytes), called under the lock
        self.on_error, self.on_stats = on_error, on_stats
        self.alive = True                 # False once closed or dropped
        self.closed = False
        self.up_due = 0.0                 # FIFO delay lines (latency + jitter keep order)
        self.down_due = 0.0
        self.sent = self.lost_up = self.recv = self.lost_down = 0
        self._win = [0, 0, 0, 0, transport.now()]   # stats window: up, lostup, down, lostdown
        self.quiet = lambda: True         # the client handled all it was delivered (lockstep)
        self.dongle = dongle_of(drone.uri)
        self.air = LinkAir()              # its share of its Crazyradio (Transport.set_airtime)

    def send(self, header: int, data: bytes) -> None:
        """Uplink: a packet from the client to the drone."""
        self.transport.uplink(self, header, data)

    def close(self) -> None:
        self.transport.close_link(self)

    def carried(self, up: bool) -> None:
        """A packet put on the air this way (counted in the totals and the stats window)."""
        if up:
            self.sent += 1
            self._win[0] += 1
        else:
            self._win[2] += 1

    def lose(self, up: bool) -> None:
        """A carried packet that did not arrive."""
        if up:
            self.lost_up += 1
            self._win[1] += 1
        else:
            self.lost_down += 1
            self._win[3] += 1

    def stats(self, now: float, airtime: Airtime) -> dict | None:
        """cflib's radio link statistics for the window that ends `now` (None before
        STATS_PERIOD_S has passed); starts the next window."""
        up, lost_up, down, lost_down, t0 = self._win
        span = now - t0
        if span < STATS_PERIOD_S:
            return None
        quality = 100.0 * (1.0 - (lost_up + lost_down) / max(up + down, 1))
        stats = {"link_quality": quality, "uplink_rssi": 40.0,
                 "uplink_rate": up / span, "downlink_rate": (down - lost_down) / span,
                 "uplink_congestion": 0.0, "downlink_congestion": 0.0}
        if airtime.per_tick:              # cflib's: the share of transactions that carried data
            stats["uplink_congestion"] = airtime.congestion(self.dongle, up - lost_up, span)
            stats["downlink_congestion"] = airtime.congestion(self.dongle, down - lost_down, span)
        self._win = [0, 0, 0, 0, now]
        return stats


class Transport:
    """Every link of one simulated swarm (see the module docstring). `now` is the swarm's clock;
    `lockstep` leaves the delayed packets to `run_due` (no delay thread)."""

    def __init__(self, now, receive, rng, lockstep: bool = False):
        self.now, self.receive, self.lockstep = now, receive, lockstep
        self.lines = FaultLines(rng, lockstep)
        self.lock = threading.RLock()
        self.endpoints: list[Endpoint] = []
        self._by_uri: dict[str, Endpoint] = {}
        self.closed = False
        self.reporting = 0                # link-error reports still running in their threads
        self.delay = DelayLine(now, self.lock, lockstep)
        self.outbox: list | None = None   # set while a tick emits its log blocks (one burst)
        self._uplinks: deque = deque()    # (link, header, data, arrival t): see crtp.deferred
        self.airtime = Airtime()

    def set_airtime(self, tps: float | None = CRAZYRADIO_TPS, tick_s: float = 0.01) -> None:
        """Share `tps` transactions per second among the open links of each Crazyradio (the
        dongle index of their URIs), counted per tick of `tick_s`; None: unlimited (default)."""
        with self.lock:
            self.airtime.set(tps, tick_s)

    # the delay line (one home: delay.DelayLine)
    @property
    def pending(self) -> list:
        return self.delay.pending

    def schedule(self, due: float, fn) -> None:
        self.delay.schedule(due, fn)

    def run_due(self, t: float) -> None:
        self.delay.run_due(t)

    def run_pending(self) -> None:
        self.delay.run_pending()

    # ------------------------------------------------------------ registry
    def add(self, ep: Endpoint) -> None:
        """(lock held) Serve `ep` at its URI."""
        self.endpoints.append(ep)
        self._by_uri[normalize_uri(ep.uri)] = ep

    def has(self, uri: str) -> bool:
        return normalize_uri(uri) in self._by_uri

    def lookup(self, uri: str) -> Endpoint | None:
        return self._by_uri.get(normalize_uri(uri))

    def rename(self, ep: Endpoint, new: str) -> bool:
        """(lock held) Serve `ep` at `new` only; False (and a warning) where `new` is another's."""
        other = self._by_uri.get(normalize_uri(new))
        if other is not None and other is not ep:
            log.warning("%s: config block names %s, already another drone's; keeping %s", ep.uri, new, ep.uri)
            return False
        del self._by_uri[normalize_uri(ep.uri)]
        self._by_uri[normalize_uri(new)] = ep
        ep.uri = new
        return True

    def scan(self, address: int | None = None) -> list[str]:
        """The URIs that answer a scan (on `address`, if given): not dropped, not powered off."""
        return [ep.uri for ep in self.endpoints if not (ep.dropped or ep.nrf_off)
                and (address is None or address_of(ep.uri) == address)]

    # --------------------------------------------------------------- links
    def open_link(self, ep: Endpoint, deliver, on_error=None, on_stats=None, resends=True) -> Link:
        with self.lock:
            self.flush_deferred()            # the previous client's last setpoints, before it is cut
            link = Link(self, ep, deliver, on_error, on_stats, resends)
            self.airtime.opened(link.dongle)
            old = ep.link
            if old is not None:              # one client per drone: the previous one is cut off
                old.alive = False
                self.report_lost(old)
            ep.link = link
            ep.connected = True
            now = self.now()
            if ep.first_open is None:
                ep.first_open = now
            if ep.dropped or ep.nrf_off:     # nothing acks: the driver reports the link lost
                link.alive = False
                self.schedule(now + LINK_LOST_AFTER_S, lambda: self.report_lost(link))
            return link

    def close_link(self, link: Link) -> None:
        with self.lock:
            self.flush_deferred()            # what was sent before the close still arrives
            if not link.closed:
                self.airtime.closed(link.dongle)
            link.closed = True
            link.alive = False
            if link.drone.link is link:
                link.drone.link = None
                link.drone.connected = False

    def cut(self, ep: Endpoint, at: float) -> None:
        """(lock held) The drone stops answering its client: 'Too many packets lost' after the
        driver's silence timeout."""
        ep.connected = False
        link = ep.link
        if link is not None:
            link.alive = False
            self.schedule(at + LINK_LOST_AFTER_S, lambda: self.report_lost(link))

    def report_lost(self, link: Link):
        """Like the Crazyradio driver: its own thread reports the error (the client's
        connection_lost handlers then run there, never in the simulation thread)."""
        if not link.closed and link.on_error is not None:
            cb = link.on_error

            def report():
                try:
                    cb("Too many packets lost")
                finally:
                    with self.lock:
                        self.reporting -= 1
            with self.lock:
                self.reporting += 1
            threading.Thread(target=report, name="MockRadioLinkError", daemon=True).start()

    # ------------------------------------------------------------- traffic
    def uplink(self, link: Link, header: int, data: bytes) -> None:
        fl = link.drone.faults
        if crtp.deferred(header) and not (fl.uplink_loss or fl.latency_ms or fl.jitter_ms):
            self._uplinks.append((link, header, data, self.now()))
            return
        with self.lock:
            self.flush_deferred()
            if not link.alive or self.closed:
                return
            if self._on_air(link, header, True, self.now()) is None:
                return
            link.carried(True)
            if self.lines.loses(link, header, fl.uplink_loss, data):
                link.lose(True)
                return
            due = self.lines.delayed(link, "up_due", header, self.now(), data)
            if due is None:
                self._receive(link, header, data)
            else:
                self.schedule(due, lambda: self._receive(link, header, data))
        self.run_pending()

    def flush_deferred(self) -> None:
        """(lock held) The deferred setpoints, in arrival order, stamped with their arrival time."""
        q = self._uplinks
        while q:
            link, header, data, t = q.popleft()
            if link.alive and not self.closed and self._on_air(link, header, True, t) is not None:
                link.carried(True)
                self._receive(link, header, data, t)

    def _receive(self, link, header, data, t=None):
        if link.alive:
            self.receive(link.drone, header, data, self.now() if t is None else t)

    def downlink(self, ep: Endpoint, header: int, data: bytes) -> None:
        """(lock held) A packet from drone `ep` to its client, if one is connected."""
        link = ep.link
        if link is None or not link.alive or ep.nrf_off:
            return
        ep.tx += 1
        ep.tx_total += 1
        now = self.now()
        wait = self._on_air(link, header, False, now)
        if wait is None:
            return
        link.carried(False)
        if self.lines.loses(link, header, ep.faults.downlink_loss, data):
            link.lose(False)
            return
        link.recv += 1
        due = self.lines.delayed(link, "down_due", header, now + wait, data)
        if due is None and wait:           # it waited for airtime in the firmware's queue
            due = now + wait
        if due is not None:
            self.schedule(due, lambda: link.alive and link.deliver(header, data))
        elif self.outbox is not None:      # the simulation tick: after its work (fewer GIL handoffs)
            self.outbox.append((link.deliver, header, data))
        else:
            link.deliver(header, data)

    def _on_air(self, link: Link, header: int, up: bool, t: float) -> float | None:
        """(lock held) When a packet gets airtime on its link's Crazyradio, as a delay (0.0: now):
        at once with the model off and for requests / replies (retried until acked, safelink); a
        streamed packet past the link's share is late, or lost once the firmware's queue is full
        (None, counted; airtime.Airtime.grant)."""
        if not self.airtime.per_tick or not crtp.lossy(header) or self.lines.wall_paced(header):
            return 0.0
        wait = self.airtime.grant(link.air, link.dongle, up, t)
        if wait is None:
            link.carried(up)
            link.lose(up)
        return wait

    # ------------------------------------------------------------- stats
    def stats(self) -> None:
        """(lock held) Each link's statistics window, to its client every STATS_PERIOD_S."""
        now = self.now()
        for ep in self.endpoints:
            link = ep.link
            if link is None or link.on_stats is None or not link.alive:
                continue
            stats = link.stats(now, self.airtime)
            if stats is not None:
                self.pending.append((link.on_stats, (stats,)))

    def wait_quiet(self, timeout: float = 5.0) -> bool:
        """Lockstep: wait (wall time) until every client has handled every packet delivered so far
        (each link's `quiet()`, set by its driver) and no link-error report is still running.
        False on timeout."""
        end = time.monotonic() + timeout
        links = [ep.link for ep in self.endpoints]   # plain reads: no lock, the readers run freely
        while self.reporting > 0 or not all(ln is None or not ln.alive or ln.quiet() for ln in links):
            if time.monotonic() > end:
                return False
            time.sleep(2e-5)
        return True

    # ------------------------------------------------------------- close
    def shutdown(self) -> None:
        """Stop the delay line; every open link sees a link error (as from a powered-off drone)."""
        self.closed = True
        self.delay.stop()
        with self.lock:
            links = [ep.link for ep in self.endpoints if ep.link is not None]
            for link in links:
                link.alive = False
        for link in links:
            self.report_lost(link)
