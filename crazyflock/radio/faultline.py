"""The link faults' dice (`FaultConfig`: loss, latency, jitter, from `latency_at_s` when set),
one home for both directions.

A loss fault drops only what a real link loses (streamed data, and the requests the client
resends itself); latency and jitter keep each direction of a link first in, first out. In
lockstep the dice come from their own generator and cflib's wall-paced pings never roll them,
so the same seed gives the same flight however many pings a connect sends.
"""

from __future__ import annotations

from crazyflock.radio import crtp


class FaultLines:
    """The loss and delay decisions of one swarm's links (called with the transport's lock)."""

    def __init__(self, rng, lockstep: bool):
        self.rng, self.lockstep = rng, lockstep

    def loses(self, link, header: int, p: float, data: bytes = b"\x00") -> bool:
        """The loss fault's die for one packet, either way: only traffic a loss may drop rolls
        it (so the dice a run draws do not depend on its requests)."""
        droppable = crtp.lossy(header) or (link.resends and crtp.resent(header))
        return bool(p) and droppable and not self.wall_paced(header, data) and self.rng.random() < p

    def delayed(self, link, attr: str, header: int, now: float,
                data: bytes = b"\x00") -> float | None:
        """When the latency / jitter fault delivers this packet (FIFO on the link's `attr`
        delay line: `up_due` or `down_due`); None: now."""
        fl = link.drone.faults
        if not (fl.latency_ms or fl.jitter_ms) or not self.delays(header, data):
            return None
        if fl.latency_at_s is not None and not self.latency_started(link.drone, now):
            return None
        jit = self.rng.random() * fl.jitter_ms if fl.jitter_ms else 0.0
        due = max(getattr(link, attr), now + (fl.latency_ms + jit) / 1000.0)
        setattr(link, attr, due)
        return due

    @staticmethod
    def latency_started(ep, now: float) -> bool:
        """The latency / jitter fault is on at `now`: from the start (latency_at_s None), else from
        latency_at_s after the drone's link first opened. A packet sent before then is not delayed;
        one after it waits behind nothing older (the delay lines stay first in, first out)."""
        at = ep.faults.latency_at_s
        return at is None or (ep.first_open is not None and now - ep.first_open >= at)

    def delays(self, header: int, data: bytes = b"\x00") -> bool:
        """Latency faults delay this packet. Lockstep: only the streamed traffic; a request /
        reply exchange (connect, parameters, log setup, supervisor) takes no simulated time, as
        firmware time stands still while the station waits for replies."""
        return not self.lockstep or (crtp.lossy(header) and not self.wall_paced(header, data))

    def wall_paced(self, header: int, data: bytes = b"\x00") -> bool:
        """Lockstep: cflib's link pings (port 15 channel 0, payload 0x00...) are paced by wall
        time, so they never roll the link's loss / jitter dice: how many a connect sends must not
        change the flight (same seed, same ticks.csv). Other echoes (the station's round-trip
        probes, sent on its clock) are streamed traffic like any other."""
        return self.lockstep and header & 0xF3 == 0xF0 and data[:1] == b"\x00"
