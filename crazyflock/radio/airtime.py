"""Airtime: the links of one Crazyradio share its transactions per second (docs/radio.md, "Airtime").

A Crazyradio serves one transaction at a time: one uplink packet (or an empty poll) and its ACK,
which carries at most one downlink packet; cflib's driver threads of the links on one dongle take
turns. `Airtime` gives each open link its share of a tick's transactions and says whether a
streamed packet gets on the air; replies and requests always pass (the link layer retries them
until acked). An uplink packet past the share is carried, on airtime the link owes: cflib's
`RadioDriver.send_packet` blocks (its out queue holds one packet) until the radio has sent the one
before, so on a Crazyradio a burst of commands is late, never lost; the debt is paid from the
link's next ticks, where its downlink (log data, whose firmware queue overflows) is lost instead.
Off (`per_tick` 0) unless `Transport.set_airtime` turns it on (`crazyflock fly --dry-run` does,
at the flight file's `dry_run.crazyradio_tps`).
"""

from __future__ import annotations

from crazyflock.limits import CRAZYRADIO_TPS  # noqa: F401 -- the figure's home (its sources there)

AIRTIME_BURST = 2.0   # transactions a link may save up beyond its share of one tick (queued packets)
FIRMWARE_TX_QUEUE = 200   # crtp.c's CRTP_TX_QUEUE_SIZE: the downlink a drone holds for the radio


class LinkAir:
    """One link's airtime account: the tick it counts, its credit, what it carried this tick."""

    __slots__ = ("tick", "credit", "up", "down", "lost_up", "lost_down", "late_up", "late_down",
                 "queue_until")

    def __init__(self):
        self.tick = -1                # the tick `up` / `down` count
        self.credit = 0.0             # transactions it may still start (< 0: owed)
        self.up = self.down = 0       # streamed packets it carried this tick, each way
        self.lost_up = self.lost_down = 0   # streamed packets airtime refused
        self.late_up = 0              # uplink packets carried on owed airtime (late on a Crazyradio)
        self.late_down = 0            # downlink packets that waited in the firmware's TX queue
        self.queue_until = -1.0       # when the last of them gets its transaction


class Airtime:
    """Per-Crazyradio airtime of one swarm (called with the transport's lock held)."""

    def __init__(self):
        self.per_tick = 0.0           # transactions per Crazyradio per tick; 0: unlimited
        self.tick_s = 0.01
        self._on_dongle: dict = {}    # Crazyradio index -> links open on it (not closed)
        self.refused = [0, 0]         # streamed packets refused so far, up and down (all links)
        self.late = 0                 # uplink packets carried on owed airtime (all links)
        self.late_down = 0            # downlink packets that waited for a transaction (all links)

    def set(self, tps: float | None, tick_s: float) -> None:
        self.per_tick = float(tps) * tick_s if tps else 0.0
        self.tick_s = tick_s

    def opened(self, dongle) -> None:
        self._on_dongle[dongle] = self._on_dongle.get(dongle, 0) + 1

    def closed(self, dongle) -> None:
        self._on_dongle[dongle] -= 1

    def share(self, dongle) -> float:
        """Transactions per tick each link open on `dongle` gets."""
        return self.per_tick / max(self._on_dongle.get(dongle, 1), 1)

    def grant(self, air: LinkAir, dongle, up: bool, t: float) -> float | None:
        """When a streamed packet at time `t` gets its transaction: 0.0 now, a delay in s, None
        lost. Each tick a link earns its share; a transaction carries one packet each way, so a
        tick costs max(up, down) packets. An uplink packet past the share is carried on owed
        airtime (cflib's send blocks until the radio takes it: late, not lost; counted in
        `late_up`, the lateness not timed), repaid from later ticks. A downlink packet past it
        waits in the firmware's TX queue (crtp.c, FIFO, FIRMWARE_TX_QUEUE packets) for a later
        transaction: delivered that much later (`late_down`), lost only when that queue is full."""
        tick = int(t / self.tick_s + 1e-6)
        if tick > air.tick:                      # (a late stamp counts in the current tick)
            share = self.share(dongle)
            air.credit = min(air.credit + share * (tick - air.tick), share + AIRTIME_BURST)
            air.tick, air.up, air.down = tick, 0, 0
        if up:
            air.up += 1
            if air.up <= air.down:               # rides on a transaction already paid for
                return 0.0
            if air.credit < 1.0:                 # the sender waits for its turn: late, carried
                air.late_up += 1
                self.late += 1
            air.credit -= 1.0
            return 0.0
        air.down += 1
        queued = air.queue_until > t             # older packets still wait: first in, first out
        if not queued and (air.down <= air.up or air.credit >= 1.0):
            if air.down > air.up:
                air.credit -= 1.0
            return 0.0
        share = self.share(dongle)
        due = max(t + max(0.0, 1.0 - air.credit) / share * self.tick_s, air.queue_until)
        if (due - t) / self.tick_s * share > FIRMWARE_TX_QUEUE:   # the queue is full: dropped
            air.down -= 1
            air.lost_down += 1
            self.refused[1] += 1
            return None
        air.credit -= 1.0
        air.queue_until = due
        air.late_down += 1
        self.late_down += 1
        return due - t

    def congestion(self, dongle, carried: int, span: float) -> float:
        """cflib's congestion figure: the share of the link's transactions that carried data."""
        slots = max(self.share(dongle) * span / self.tick_s, 1.0)
        return min(carried / slots, 1.0)

