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


class LinkAir:
    """One link's airtime account: the tick it counts, its credit, what it carried this tick."""

    __slots__ = ("tick", "credit", "up", "down", "lost_up", "lost_down", "late_up")

    def __init__(self):
        self.tick = -1                # the tick `up` / `down` count
        self.credit = 0.0             # transactions it may still start (< 0: owed)
        self.up = self.down = 0       # streamed packets it carried this tick, each way
        self.lost_up = self.lost_down = 0   # streamed packets airtime refused
        self.late_up = 0              # uplink packets carried on owed airtime (late on a Crazyradio)


class Airtime:
    """Per-Crazyradio airtime of one swarm (called with the transport's lock held)."""

    def __init__(self):
        self.per_tick = 0.0           # transactions per Crazyradio per tick; 0: unlimited
        self.tick_s = 0.01
        self._on_dongle: dict = {}    # Crazyradio index -> links open on it (not closed)
        self.refused = [0, 0]         # streamed packets refused so far, up and down (all links)
        self.late = 0                 # uplink packets carried on owed airtime (all links)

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

    def grant(self, air: LinkAir, dongle, up: bool, t: float) -> bool:
        """Whether a streamed packet at time `t` gets a transaction. Each tick a link earns its
        share; a transaction carries one packet each way, so a tick costs max(up, down) packets.
        A downlink packet past the share is refused (the caller counts it lost: the firmware's
        queue overflows); an uplink packet past it is carried on owed airtime (cflib's send blocks
        until the radio takes it: late, not lost; counted in `late_up`), repaid from later ticks."""
        tick = int(t / self.tick_s + 1e-6)
        if tick > air.tick:                      # (a late stamp counts in the current tick)
            share = self.share(dongle)
            air.credit = min(air.credit + share * (tick - air.tick), share + AIRTIME_BURST)
            air.tick, air.up, air.down = tick, 0, 0
        if up:
            air.up += 1
            if air.up <= air.down:               # rides on a transaction already paid for
                return True
            if air.credit < 1.0:                 # the sender waits for its turn: late, carried
                air.late_up += 1
                self.late += 1
            air.credit -= 1.0
            return True
        air.down += 1
        if air.down <= air.up:
            return True
        if air.credit >= 1.0:
            air.credit -= 1.0
            return True
        air.down -= 1
        air.lost_down += 1
        self.refused[1] += 1
        return False

    def congestion(self, dongle, carried: int, span: float) -> float:
        """cflib's congestion figure: the share of the link's transactions that carried data."""
        slots = max(self.share(dongle) * span / self.tick_s, 1.0)
        return min(carried / slots, 1.0)

