"""The bounds every input shares (flight files, `sim`, `sitl`): one home, so that a seed or a
position means the same thing everywhere. docs/flying.md ("Limits") lists them."""

from __future__ import annotations

import math

from crazyflock.errors import UserError

# Positions (arena corners, starts, posts, the leader, a frame offset, sitl starts), metres
# from the origin: a Lighthouse system covers a room of a few metres, 16 base stations a hall.
WORLD_LIMIT_M = 100.0
SEED_MAX = 2**32 - 1             # seeds are 0 .. 2**32 - 1 (numpy's legacy seed range)
MAX_DRONES = 64                  # a flight file's drones (Crazyradio addresses, one station)
SITL_MAX_DRONES = 100            # `sitl --n`: UDP ports / server threads of one process
SIM_MAX_N = 1000                 # `sim --n`: robots per swarm
SIM_MAX_TRIALS = 10_000          # `sim --trials`: episodes in one batch
SIM_MAX_PAIRS = 20_000_000       # trials x n^2: the batch's pairwise arrays (~160 MB float64 each)
SIM_MAX_STEPS = 100_000          # `sim --steps`: 1000 s at the paper's dt = 0.01 s
MAX_LATENCY_TICKS = 100          # message latency (flight file comm.latency_ticks, `sim --latency`)
# Crazyradio transactions per second (one uplink packet, or an empty poll, and its ACK, which
# carries at most one downlink packet): "about 500 packets per second" (Bitcraze wiki, Crazyradio
# USB and radio protocol; no buffering in the dongle, each packet's ACK goes back over USB before
# the next is sent): the legacy USB protocol cflib 0.1.34 speaks. Crazyradio 2.0's inline mode
# (firmware 5.1, not used by cflib 0.1.34) reaches ~1300 in total. Sources: docs/radio.md,
# "Airtime". The station's radio-budget warning (safety.radio_max_packets_per_s) and the dry run's
# airtime model (dry_run.crazyradio_tps) both default to it.
CRAZYRADIO_TPS = 500.0


def check_seed(value, where: str) -> int:
    """A seed in 0..SEED_MAX (an int, not a bool), or a UserError at `where`."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= SEED_MAX:
        raise UserError(f"{where}: a seed is a whole number in 0..{SEED_MAX}, got {value!r}")
    return value


def check_number(value, where: str, lo: float, hi: float, *, lo_open: bool = False) -> float:
    """A finite number in [lo, hi] (or (lo, hi] with lo_open), or a UserError at `where`."""
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
          and (value > lo if lo_open else value >= lo) and value <= hi)
    if not ok:
        left = "(" if lo_open else "["
        raise UserError(f"{where}: expected a finite number in {left}{lo:g}, {hi:g}], got {value!r}")
    return float(value)
