"""The latest state of every drone, as its log blocks deliver it: one row per drone in
preallocated arrays, written by cflib's incoming-packet threads under one lock, copied into a
`Snapshot` each tick. Each state's age counts from when the drone stamped it (its firmware log
timestamp), not from when it arrived. No cflib here: `link.SwarmLink` feeds it.
"""

from __future__ import annotations

import operator
import threading
from dataclasses import dataclass

import numpy as np

STATE_VARS = ["stateEstimate.x", "stateEstimate.y", "stateEstimate.z",
              "stateEstimate.vx", "stateEstimate.vy", "stateEstimate.vz"]      # 24 bytes: 1 block
STATE_ROW = operator.itemgetter(*STATE_VARS)
STATUS_REQUIRED = ["pm.vbat", "kalman.varPX", "kalman.varPY"]
STATUS_OPTIONAL = ["lighthouse.bsActive", "supervisor.info"] + [f"motor.m{k}" for k in range(1, 5)]
# supervisor.info rides in the 100 Hz state block when the TOC has it (24 + 2 bytes: the 26 a log
# packet carries): the hand-overs (land, stop) are confirmed on bits as fresh as the state
STATE_SUPERVISOR = "supervisor.info"
MOTORS = [f"motor.m{k}" for k in range(1, 5)]


@dataclass
class Snapshot:
    pos: np.ndarray        # (N, 3) world, m
    vel: np.ndarray        # (N, 3) world, m/s
    age: np.ndarray        # (N,) s since the last state packet (inf: never)
    vbat: np.ndarray       # (N,) V (nan: not yet)
    var: np.ndarray        # (N,) max(kalman.varPX, varPY), m^2
    bs_active: np.ndarray  # (N,) number of base stations seen (-1: not logged)
    lq: np.ndarray         # (N,) link quality 0..100 (nan: driver gives none)
    lost: np.ndarray       # (N,) bool: link lost (connection_lost fired)
    sup: np.ndarray | None = None        # (N,) supervisor.info bits (-1: not logged yet)
    sup_age: np.ndarray | None = None    # (N,) s since those bits arrived (inf: never)
    motors: np.ndarray | None = None     # (N,) sum of motor.m1..m4 outputs (nan: not logged)
    status_age: np.ndarray | None = None  # (N,) s since the status block (motors) arrived
    delay: np.ndarray | None = None       # (N,) s one-way link delay measured (in `age` already)
    delay_recent: np.ndarray | None = None  # (N,) s the same from the last PROBE_RECENT echoes only


class LatestStates:
    """Every drone's newest state block (position, velocity, supervisor bits) and status block
    (battery, position variance, base stations, motors), link quality and link loss, with the
    times they came (the flight's clock, `now`) and the count of state packets and of the gaps in
    their firmware timestamps."""

    def __init__(self, n: int, now):
        self.n, self._now = n, now
        self.lock = threading.Lock()
        self._pv = np.full((n, 6), np.nan)             # stateEstimate x y z vx vy vz, one row each
        self._t_rx = np.full(n, -np.inf)
        self._lag_min = np.full(n, np.inf)             # least (receive time - firmware stamp)
        self._late = np.zeros(n)                       # the last state's delay beyond that least
        self._fw_ts = [-1] * n                         # last state packet's firmware timestamp
        self._vbat = np.full(n, np.nan)
        self._var = np.full(n, np.nan)
        self._bs = np.full(n, -1, dtype=np.int64)
        self._sup = np.full(n, -1, dtype=np.int64)      # supervisor.info bitfield (log)
        self._t_sup = np.full(n, -np.inf)
        self._motors = np.full(n, np.nan)               # motor.m1..m4 summed (status block)
        self._t_status = np.full(n, -np.inf)
        self.lq = np.full(n, np.nan)                   # link quality (cflib's link statistics)
        self.lost = np.zeros(n, dtype=bool)            # connection_lost fired
        self.state_packets = np.zeros(n, dtype=np.int64)
        self.state_missed = np.zeros(n, dtype=np.int64)   # gaps in the firmware's log timestamps

    def mark_lost(self, i: int) -> None:
        with self.lock:
            self.lost[i] = True

    def on_state(self, i, ts, d, period) -> None:
        """A state block (cflib's thread): ts its firmware timestamp (ms), period the block's."""
        now = self._now()
        row = STATE_ROW(d)     # this callback runs 100 times a second per drone: one row write
        sup = d.get(STATE_SUPERVISOR)
        lag = now - ts / 1000.0
        with self.lock:
            self._pv[i] = row
            self._t_rx[i] = now
            # a state's age counts from when the drone stamped it: the delay of this packet beyond
            # the least seen (jitter, queueing) is added to the age since it arrived; the least
            # creeps up 1e-4 s per s so that clock drift cannot accumulate
            low = min(lag, self._lag_min[i] + 1e-4 * period / 1000.0)
            self._lag_min[i], self._late[i] = low, lag - low
            if sup is not None:
                self._sup[i], self._t_sup[i] = int(sup), now
            last, self._fw_ts[i] = self._fw_ts[i], ts
        self.state_packets[i] += 1
        if last >= 0 and ts > last:
            self.state_missed[i] += max(0, int(round((ts - last) / period)) - 1)

    def on_status(self, i, d) -> None:
        """A status block (cflib's thread)."""
        now = self._now()
        with self.lock:
            self._vbat[i] = d["pm.vbat"]
            self._var[i] = max(d["kalman.varPX"], d["kalman.varPY"])
            self._t_status[i] = now
            if STATE_SUPERVISOR in d:
                self._sup[i], self._t_sup[i] = int(d[STATE_SUPERVISOR]), now
            if MOTORS[0] in d:
                self._motors[i] = float(sum(d.get(m, 0) for m in MOTORS))
            if "lighthouse.bsActive" in d:
                self._bs[i] = bin(int(d["lighthouse.bsActive"])).count("1")

    def snapshot(self, now: float, delay: np.ndarray, recent: np.ndarray | None = None) -> Snapshot:
        """The latest states at `now`; each age since the drone stamped it: since it arrived, plus
        its delay beyond the least seen, plus `delay` (the measured one-way link delay); `recent`:
        that delay from the last few echoes only (the in-flight link-delay check reads it)."""
        with self.lock:
            return Snapshot(self._pv[:, :3].copy(), self._pv[:, 3:].copy(),
                            now - self._t_rx + self._late + delay,
                            self._vbat.copy(), self._var.copy(), self._bs.copy(), self.lq.copy(),
                            self.lost.copy(), self._sup.copy(), now - self._t_sup,
                            self._motors.copy(), now - self._t_status, delay, recent)

    def supervisor(self, idx) -> list[int]:
        """The logged supervisor.info bits of drones idx (-1: not logged yet)."""
        with self.lock:
            return [int(self._sup[i]) for i in idx]
