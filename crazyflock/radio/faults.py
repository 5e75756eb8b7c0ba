"""Fault injection knobs for one simulated drone.

Every time below is in seconds since that drone's link first opened (the first time any
client connected to it through this MockRadio or SITL server), so a fault lands at the same
point of a flight whatever the preflight took. A drone that is never connected never faults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from crazyflock.errors import UserError


@dataclass
class FaultConfig:
    uplink_loss: float = 0.0          # probability a packet to the drone is lost (after retries)
    downlink_loss: float = 0.0        # probability a packet from the drone is lost
    latency_ms: float = 0.0           # one-way added latency, each direction
    jitter_ms: float = 0.0            # uniform extra one-way delay in [0, jitter_ms] (order kept)
    latency_at_s: float | None = None  # latency_ms / jitter_ms apply from then on (None: from the start)
    link_drop_at_s: float | None = None          # link goes silent for good (connection_lost)
    lighthouse_dropout_at_s: float | None = None  # estimate freezes, kalman variances grow
    lighthouse_dropout_s: float = float("inf")    # how long the dropout lasts
    low_battery_at_s: float | None = None         # battery sags below pm.lowVoltage
    position_noise_m: float = 0.002               # Lighthouse estimate noise (1 sigma, per axis)

    def __post_init__(self):
        self.validate()

    def validate(self, where: str = "faults") -> None:
        """Raise UserError naming the bad field (values come from flight files and CLI flags)."""
        for name in ("uplink_loss", "downlink_loss"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise UserError(f"{where}:{name}: must be a probability in [0, 1], got {v!r}")
        for name in ("latency_ms", "jitter_ms", "position_noise_m", "lighthouse_dropout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v >= 0.0 and not math.isnan(v)):
                raise UserError(f"{where}:{name}: must be a number >= 0, got {v!r}")
        for name in ("latency_at_s", "link_drop_at_s", "lighthouse_dropout_at_s", "low_battery_at_s"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and v >= 0.0):
                raise UserError(f"{where}:{name}: must be a time in seconds >= 0 or null, got {v!r}")

    @classmethod
    def from_dict(cls, d: dict | None, where: str = "faults") -> "FaultConfig":
        """Build from a mapping (e.g. a flight file's dry-run section); unknown keys are errors."""
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise UserError(f"{where}: must be a mapping of fault settings")
        known = {f.name for f in fields(cls)}
        for k in d:
            if k not in known:
                raise UserError(f"{where}:{k}: unknown fault (known: {', '.join(sorted(known))})")
        cfg = cls.__new__(cls)
        for f in fields(cls):
            setattr(cfg, f.name, d.get(f.name, f.default))
        cfg.validate(where)
        return cfg
