"""The CRTP services of one emulated Crazyflie: what crazyflie-firmware answers on each port.

`Firmware.handle(header, data, t)` consumes one uplink packet and emits replies through
`sim.emit(i, header, payload)`; `Firmware.log_tick(t, values)` emits the due log blocks.
Physics lives in `physics.Fleet` (arrays over all drones); this file only decodes packets
and writes setpoints / supervisor state into those arrays, so it holds no flight dynamics.
Reference for the wire formats: cflib's client side (log.py, param.py, toc.py, commander.py,
high_level_commander.py, supervisor.py, platformservice.py, localization.py, mem/).
"""

from __future__ import annotations

import errno
import logging
import math
import struct

import numpy as np

from crazyflock.radio import console as C
from crazyflock.radio import memory as M
from crazyflock.radio import toc as T
from crazyflock.radio import trajectory as TR
from crazyflock.radio.physics import G, HL_FLYING, HL_LANDING

log = logging.getLogger(__name__)

PROTOCOL_VERSION = 12         # supervisor port, current generic-commander types, v2 TOCs
FIRMWARE_VERSION = b"2025.02+crazyflock"
# ports
(P_CONSOLE, P_PARAM, P_COMMANDER, P_MEM, P_LOG, P_LOC, P_GENERIC, P_HL,
 P_SUPERVISOR) = 0, 2, 3, 4, 5, 6, 7, 8, 9
P_PLATFORM, P_LINK = 13, 15
LOG_MAX_BLOCKS = 16
LOG_MAX_OPS = 128
LOG_MAX_LEN = 26
ESTOP_WDT_S = 1.0
N_TRAJECTORIES = 10            # NUM_TRAJECTORY_DEFINITIONS
TRAJ_POLY4D, TRAJ_COMPRESSED = 0, 1
LH_PERSIST_DATA = 11           # localization generic channel


def header(port: int, channel: int) -> int:
    return ((port & 0x0F) << 4) | 0x0C | (channel & 0x03)


LOG_DATA_HEADER = header(P_LOG, 2)


class _Block:
    __slots__ = ("items", "period", "running", "next_due", "fmt", "size")

    def __init__(self):
        self.items: list[tuple[int, str]] = []   # (log var index, struct char of fetch type)
        self.period = 0.1
        self.running = False
        self.next_due = 0.0
        self.size = 0
        self.fmt = None          # (items it was built for, Struct, saturated int items): packer()

    def packer(self):
        """One precompiled Struct for [id, 24-bit ms, values...] (rebuilt when items change): a log
        packet is one pack call, not one per variable (the mock's 100 Hz hot path)."""
        if self.fmt is None or self.fmt[0] is not self.items:
            ints = tuple((k, *T.INT_RANGE[c]) for k, (_, c) in enumerate(self.items) if c in T.INT_RANGE)
            st = struct.Struct("<BHB" + "".join(c for _, c in self.items))
            self.fmt = (self.items, st, ints)
        return self.fmt


class Firmware:
    """One drone's services. Called with the radio lock held."""

    def __init__(self, sim, i: int, boot_t: float, address: int, store: dict | None = None):
        self.sim, self.i, self.boot_t = sim, i, boot_t
        self.params = [p.default for p in T.PARAM_TOC]
        for k, word in zip(("cpu.id0", "cpu.id1", "cpu.id2"),
                           (0x4B4F4C46, 0x4D4F434B, address & 0xFFFFFFFF)):
            self.params[T.PARAM_INDEX[k]] = word
        # persistent params ("EEPROM"): the dict lives on the radio's drone record, so it outlives
        # this object (a reboot builds a new Firmware); at boot stored values are applied, as
        # paramLogicStorageInit does
        self.store = {} if store is None else store
        for full, value in self.store.items():
            self._set_param(T.PARAM_INDEX[full], value, boot_t)
        self.boot_log_sent = False
        self.blocks: dict[int, _Block] = {}
        self.group_mask = 0
        self.address = address
        self.mem_service = None     # memory handlers, built on first use of port 4
        # define_trajectory's (location, type, offset, n_pieces) by trajectory id
        self.trajectories: list[tuple[int, int, int, int] | None] = [None] * N_TRAJECTORIES
        self.thrust_unlocked = False
        self.setpoints = 0          # low-level setpoint packets received (for benchmarks)

    # ------------------------------------------------------------------ util
    def emit(self, port, channel, payload: bytes):
        self.sim.emit(self.i, header(port, channel), bytes(payload))

    @property
    def f(self):
        return self.sim.f

    # --------------------------------------------------------------- dispatch
    def handle(self, hdr: int, data: bytes, t: float) -> None:
        port, ch = (hdr >> 4) & 0x0F, hdr & 0x03
        if not self.boot_log_sent:        # the console buffer filled at power-up reaches the first client
            self.boot_log_sent = True
            self._boot_log()
        try:
            if port == P_GENERIC:
                self._generic(ch, data, t)
            elif port == P_LOG:
                self._log(ch, data, t)
            elif port == P_PARAM:
                self._param(ch, data, t)
            elif port == P_HL:
                self._hl(data, t)
            elif port == P_COMMANDER:
                self._legacy_rpyt(data, t)
            elif port == P_SUPERVISOR:
                self._supervisor(ch, data, t)
            elif port == P_LINK:
                self._link(ch, data)
            elif port == P_PLATFORM:
                self._platform(ch, data, t)
            elif port == P_MEM:
                self._mem(ch, data)
            elif port == P_LOC:
                self._loc(ch, data, t)
        except (struct.error, IndexError) as exc:   # malformed packet: firmware drops it
            log.debug("drone %d: dropped malformed packet port %d ch %d: %s", self.i, port, ch, exc)

    # ---------------------------------------------------------------- console
    def console(self, text: str) -> None:
        """Print on the console (CRTP port 0, channel 0), as DEBUG_PRINT does."""
        for pk in C.packets(text):
            self.emit(P_CONSOLE, 0, pk)

    def _boot_log(self):
        p = self.params
        ids = tuple(int(p[T.PARAM_INDEX[f"cpu.id{k}"]]) for k in range(3))
        decks = [d.name for d in T.PARAM_TOC if d.group == "deck" and p[T.PARAM_INDEX[d.full]]]
        est = {1: "Complementary (1)", 2: "Kalman (2)"}.get(int(p[T.PARAM_INDEX["stabilizer.estimator"]]),
                                                            "Kalman (2)")
        ctrl = {1: "PID (1)", 2: "Mellinger (2)", 3: "INDI (3)", 4: "Brescianini (4)", 5: "Lee (5)"}.get(
            int(p[T.PARAM_INDEX["stabilizer.controller"]]), "PID (1)")
        self.console(C.boot_log(ids, int(p[T.PARAM_INDEX["cpu.flash"]]), FIRMWARE_VERSION.decode(),
                                (T.FIRMWARE_COMMIT or "unknown")[:12], decks, est, ctrl))

    # ------------------------------------------------------------ link/platform
    def _link(self, ch, data):
        if ch == 0:            # echo (cflib latency ping)
            self.emit(P_LINK, 0, data)
        elif ch == 1:          # source: magic string tells cflib to ask the protocol version
            self.emit(P_LINK, 1, b"Bitcraze Crazyflie".ljust(30, b"\0")[:30])
        elif ch == 2:          # sink
            pass

    def _platform(self, ch, data, t):
        if ch == 1:            # version
            cmd = data[0]
            if cmd == 0:
                self.emit(P_PLATFORM, 1, bytes([0, PROTOCOL_VERSION]))
            elif cmd == 1:
                self.emit(P_PLATFORM, 1, bytes([1]) + FIRMWARE_VERSION[:29])
            elif cmd == 2:
                self.emit(P_PLATFORM, 1, bytes([2]) + b"CF21")
        elif ch == 0:          # platform commands (legacy arming / recovery)
            cmd = data[0]
            if cmd == 1:
                self._arm(bool(data[1]))
            elif cmd == 2:
                self._recover()

    # ---------------------------------------------------------------- memory
    @property
    def memory(self) -> M.DroneStore:
        """The drone's memory contents, kept on its radio record (outlives reconnects and this
        object: a reboot builds a new Firmware and calls DroneStore.reboot)."""
        d = self.sim.drones[self.i]
        if d.memory is None:
            d.memory = M.DroneStore(d.uri)
        return d.memory

    def _mem(self, ch, data):
        if self.mem_service is None:
            self.mem_service = M.MemoryService(self.memory, self.address)
        reply = self.mem_service.handle(ch, bytes(data))
        if reply is not None:
            self.emit(P_MEM, *reply)

    # --------------------------------------------------------------- TOCs
    def _toc(self, port, data, n, crc, item_fn):
        cmd = data[0]
        if cmd == 3:           # info v2
            self.emit(port, 0, struct.pack("<BHIBB", 3, n, crc, LOG_MAX_BLOCKS, LOG_MAX_OPS))
        elif cmd == 1:         # info v1
            self.emit(port, 0, struct.pack("<BBIBB", 1, min(n, 255), crc, LOG_MAX_BLOCKS, LOG_MAX_OPS))
        elif cmd == 2:         # item v2
            idx = data[1] | (data[2] << 8)
            if idx < n:
                self.emit(port, 0, bytes([2, data[1], data[2]]) + item_fn(idx))
        elif cmd == 0:         # item v1
            idx = data[1]
            if idx < n:
                self.emit(port, 0, bytes([0, idx]) + item_fn(idx))

    # ----------------------------------------------------------------- log
    def _log(self, ch, data, t):
        if ch == 0:
            self._toc(P_LOG, data, len(T.LOG_TOC), T.LOG_CRC, T.log_item)
            return
        if ch != 1:
            return
        cmd = data[0]
        if cmd in (0, 1, 6, 7):            # create / append (v1: 1-byte ids, v2: 2-byte ids)
            bid = data[1]
            v2 = cmd in (6, 7)
            create = cmd in (0, 6)
            if create:
                if bid in self.blocks:
                    return self.emit(P_LOG, 1, bytes([cmd, bid, errno.EEXIST]))
                if len(self.blocks) >= LOG_MAX_BLOCKS:
                    return self.emit(P_LOG, 1, bytes([cmd, bid, errno.ENOMEM]))
                block = _Block()
            else:
                block = self.blocks.get(bid)
                if block is None:
                    return self.emit(P_LOG, 1, bytes([cmd, bid, errno.ENOENT]))
            items = list(block.items)
            size = block.size
            k = 2
            step = 3 if v2 else 2
            while k + step <= len(data):
                tbyte = data[k]
                idx = (data[k + 1] | (data[k + 2] << 8)) if v2 else data[k + 1]
                k += step
                fetch = tbyte & 0x0F
                if fetch not in T.LOG_TYPE_BY_ID or idx >= len(T.LOG_TOC):
                    return self.emit(P_LOG, 1, bytes([cmd, bid, errno.ENOENT]))
                items.append((idx, T.LOG_TYPE_BY_ID[fetch][1]))
                size += T.LOG_SIZE[fetch]
            if size > LOG_MAX_LEN:
                return self.emit(P_LOG, 1, bytes([cmd, bid, errno.E2BIG]))
            if sum(len(b.items) for b in self.blocks.values()) + len(items) - len(block.items) > LOG_MAX_OPS:
                return self.emit(P_LOG, 1, bytes([cmd, bid, errno.ENOMEM]))
            block.items, block.size = items, size
            self.blocks[bid] = block
            self.emit(P_LOG, 1, bytes([cmd, bid, 0]))
        elif cmd == 2:                     # delete
            bid = data[1]
            err = 0 if self.blocks.pop(bid, None) is not None else errno.ENOENT
            self.emit(P_LOG, 1, bytes([cmd, bid, err]))
        elif cmd == 3:                     # start, period in 10 ms units
            bid = data[1]
            block = self.blocks.get(bid)
            if block is None:
                return self.emit(P_LOG, 1, bytes([cmd, bid, errno.ENOENT]))
            block.period = max(1, data[2]) * 0.01
            block.running = True
            block.next_due = t + block.period
            self.emit(P_LOG, 1, bytes([cmd, bid, 0]))
        elif cmd == 4:                     # stop
            bid = data[1]
            block = self.blocks.get(bid)
            if block is not None:
                block.running = False
            self.emit(P_LOG, 1, bytes([cmd, bid, 0 if block else errno.ENOENT]))
        elif cmd == 5:                     # reset: delete every block
            self.blocks.clear()
            self.emit(P_LOG, 1, bytes([cmd, 0, 0]))

    def log_tick(self, t, values) -> None:
        """Emit every running block that is due; `values[idx]` is the (N,) sequence of var idx."""
        half_tick = 0.5 * self.sim.tick_s
        i = self.i
        for bid, b in list(self.blocks.items()):
            if not b.running:
                continue
            for _ in range(2):           # a late tick catches up one period, as a timer queue would
                if t + half_tick < b.next_due:
                    break
                due = b.next_due          # stamped with the timer's period, as the firmware is
                b.next_due += b.period
                ms = int(round((due - self.boot_t) * 1000.0)) & 0xFFFFFF
                _, st, ints = b.packer()
                vals = [values[idx][i] for idx, _ in b.items]
                for k, lo, hi in ints:     # the firmware's saturating casts (as T.pack_value)
                    v = vals[k]
                    vals[k] = int(min(max(round(v if v == v else 0.0), lo), hi))
                self.sim.emit(i, LOG_DATA_HEADER, st.pack(bid, ms & 0xFFFF, ms >> 16, *vals))
            if b.next_due < t - 0.1:     # starved for long: drop the backlog
                b.next_due = t + b.period

    # --------------------------------------------------------------- params
    def _param_bytes(self, idx):
        p = T.PARAM_TOC[idx]
        return T.pack_value(T.PARAM_TYPES[p.ctype][1], self.params[idx])

    def _param(self, ch, data, t):
        n = len(T.PARAM_TOC)
        if ch == 0:
            self._toc(P_PARAM, data, n, T.PARAM_CRC, T.param_item)
        elif ch == 1:                      # read: [id16] -> [id16, status, value]
            idx = data[0] | (data[1] << 8)
            if idx >= n:
                return self.emit(P_PARAM, 1, bytes([data[0], data[1], errno.ENOENT]))
            self.emit(P_PARAM, 1, bytes([data[0], data[1], 0]) + self._param_bytes(idx))
        elif ch == 2:                      # write: [id16, value] -> echo of the value now held
            idx = data[0] | (data[1] << 8)
            if idx >= n:
                return
            p = T.PARAM_TOC[idx]
            if not p.ro:
                fmt = T.PARAM_TYPES[p.ctype][1]
                (value,) = struct.unpack("<" + fmt, bytes(data[2:2 + struct.calcsize(fmt)]))
                self._set_param(idx, value, t)
            self.emit(P_PARAM, 2, bytes(data[:2]) + self._param_bytes(idx))
        elif ch == 3:
            self._param_misc(data, t)

    def _param_misc(self, data, t):
        cmd = data[0]
        if cmd == 0:                       # set by name: [0, group\0name\0, type, value]
            raw = bytes(data[1:])
            g_end = raw.index(0)
            n_end = raw.index(0, g_end + 1)
            full = raw[:g_end].decode() + "." + raw[g_end + 1:n_end].decode()
            name_bytes = raw[:n_end + 1]
            idx = T.PARAM_INDEX.get(full)
            if idx is None:
                return self.emit(P_PARAM, 3, bytes([0]) + name_bytes + bytes([errno.ENOENT]))
            p = T.PARAM_TOC[idx]
            if p.ro:
                return self.emit(P_PARAM, 3, bytes([0]) + name_bytes + bytes([errno.EACCES]))
            tbyte = raw[n_end + 1]
            fmt = {v[0]: v[1] for v in T.PARAM_TYPES.values()}.get(tbyte & 0x0F)
            if fmt is None or (tbyte & 0x0F) != T.PARAM_TYPES[p.ctype][0]:
                return self.emit(P_PARAM, 3, bytes([0]) + name_bytes + bytes([errno.EINVAL]))
            (value,) = struct.unpack("<" + fmt, raw[n_end + 2:n_end + 2 + struct.calcsize(fmt)])
            self._set_param(idx, value, t)
            self.emit(P_PARAM, 3, bytes([0]) + name_bytes + bytes([0]))
            self.emit(P_PARAM, 3, struct.pack("<BH", 1, idx) + self._param_bytes(idx))
        elif cmd in (2, 3, 4, 5, 6, 7, 8):
            idx = data[1] | (data[2] << 8)
            head = bytes([cmd, data[1], data[2]])
            if idx >= len(T.PARAM_TOC):
                return self.emit(P_PARAM, 3, head + bytes([errno.ENOENT]))
            self.emit(P_PARAM, 3, head + self._param_misc_reply(cmd, idx))

    def _param_misc_reply(self, cmd, idx) -> bytes:
        """param_logic.c's answers after [cmd, id16] for an existing parameter."""
        p = T.PARAM_TOC[idx]
        fmt = T.PARAM_TYPES[p.ctype][1]
        default = T.pack_value(fmt, p.default)
        if cmd == 7:                       # extended type v2: [0, type] or ENOENT when not extended
            return bytes([0, T.EXTENDED_PERSISTENT]) if p.persistent else bytes([errno.ENOENT])
        if cmd == 2:                       # extended type v1: the type byte itself
            return bytes([T.EXTENDED_PERSISTENT if p.persistent else 0])
        if cmd == 8:                       # default value v2: read-only params have none
            return bytes([errno.ENOENT]) if p.ro else bytes([0]) + default
        if cmd == 6:                       # default value v1 (2 = PARAM_NOT_FOUND)
            return bytes([2]) if p.ro else default
        if cmd == 3:                       # store the current value, persistent params only
            if not p.persistent:
                return bytes([errno.ENOENT])
            self.store[p.full] = self.params[idx]
            return bytes([0])
        if cmd == 5:                       # clear: ENOENT when nothing was stored (storageDelete)
            return bytes([0 if self.store.pop(p.full, None) is not None else errno.ENOENT])
        # 4, state: [stored?, default, stored value]
        if p.full in self.store:
            return bytes([1]) + default + T.pack_value(fmt, self.store[p.full])
        return bytes([0]) + default

    def set_param(self, full: str, value, t):
        self._set_param(T.PARAM_INDEX[full], value, t)

    def _set_param(self, idx, value, t):
        """Store a parameter and apply its firmware effect where the simulation models one."""
        p = T.PARAM_TOC[idx]
        if p.ctype != "float":
            lo, hi = T.INT_RANGE[T.PARAM_TYPES[p.ctype][1]]
            value = int(min(max(int(value), lo), hi))
        else:
            value = float(value)
        self.params[idx] = value
        f, i, name = self.f, self.i, p.full
        if name == "kalman.resetEstimation" and value:
            init = [self.params[T.PARAM_INDEX["kalman.initial" + a]] for a in ("X", "Y", "Z", "Yaw")]
            f.reset_estimate(i, t, init[:3], math.degrees(init[3]))
        elif name == "stabilizer.stop":
            f.stab_stop[i] = bool(value)
        elif name in ("posCtlPid.xKp", "posCtlPid.yKp"):
            f.kp_xy[i] = 0.5 * (self.params[T.PARAM_INDEX["posCtlPid.xKp"]]
                                + self.params[T.PARAM_INDEX["posCtlPid.yKp"]])
        elif name == "posCtlPid.zKp":
            f.kp_z[i] = value
        elif name in ("posCtlPid.xVelMax", "posCtlPid.yVelMax"):
            f.vmax_xy[i] = max(min(self.params[T.PARAM_INDEX["posCtlPid.xVelMax"]],
                                   self.params[T.PARAM_INDEX["posCtlPid.yVelMax"]]), 0.0)
        elif name == "posCtlPid.zVelMax":
            f.vmax_z[i] = max(value, 0.0)
        elif name in ("posCtlPid.rLimit", "posCtlPid.pLimit"):
            lim = min(self.params[T.PARAM_INDEX["posCtlPid.rLimit"]],
                      self.params[T.PARAM_INDEX["posCtlPid.pLimit"]])
            f.tilt_max[i] = math.radians(min(max(lim, 1.0), 60.0))
        elif name in ("velCtlPid.vxKp", "velCtlPid.vyKp"):
            kp = 0.5 * (self.params[T.PARAM_INDEX["velCtlPid.vxKp"]]
                        + self.params[T.PARAM_INDEX["velCtlPid.vyKp"]])
            f.kv_xy[i] = G * math.radians(max(kp, 0.0))
        elif name == "velCtlPid.vzKp":
            f.kv_z[i] = 5.0 * max(value, 0.0) / 25.0

    # ------------------------------------------------------------ commanders
    def _generic(self, ch, data, t):
        f, i = self.f, self.i
        if ch == 1:                        # meta commands
            if data[0] == 0:
                (ms,) = struct.unpack("<I", bytes(data[1:5]))
                f.notify_setpoint_stop(i, t, ms / 1000.0)
            return
        if ch != 0:
            return
        self.setpoints += 1
        typ = data[0]
        body = bytes(data[1:])
        if typ == 0:                       # stop: motors off
            f.set_lowlevel(i, t, on=False)
        elif typ in (1, 8):                # velocity world (legacy: yawrate sign flipped)
            vx, vy, vz, yr = struct.unpack("<ffff", body[:16])
            if typ == 1:
                yr = -yr
            f.set_lowlevel(i, t, v=(vx, vy, vz), yawrate=yr)
        elif typ in (5, 10):               # hover: body-frame vx vy, absolute z
            vx, vy, yr, z = struct.unpack("<ffff", body[:16])
            if typ == 5:
                yr = -yr
            c, s = math.cos(math.radians(f.yaw[i])), math.sin(math.radians(f.yaw[i]))
            f.set_lowlevel(i, t, posz=True, p=(0, 0, z), v=(c * vx - s * vy, s * vx + c * vy, 0.0),
                           yawrate=yr)
        elif typ in (2, 9):                # z-distance: roll pitch yawrate + absolute z
            roll, pitch, yr, z = struct.unpack("<ffff", body[:16])
            if typ == 2:
                yr = -yr
            ax, ay = self._tilt_to_acc(roll, pitch)
            f.set_lowlevel(i, t, att=True, posz=True, p=(0, 0, z), a=(ax, ay, 0.0), yawrate=yr)
        elif typ == 7:                     # position (x, y, z, yaw deg)
            x, y, z, yaw = struct.unpack("<ffff", body[:16])
            f.set_lowlevel(i, t, posxy=True, posz=True, p=(x, y, z), yawabs=True, yaw=yaw)
        elif typ == 6:                     # full state, mm and mm/s, compressed quaternion
            v = struct.unpack("<hhhhhhhhhIhhh", body[:28])
            pos = np.array(v[0:3]) / 1000.0
            vel = np.array(v[3:6]) / 1000.0
            acc = np.array(v[6:9]) / 1000.0
            yaw = _yaw_from_compressed_quat(v[9])
            f.set_lowlevel(i, t, posxy=True, posz=True, p=pos, v=vel, a=acc, yawabs=True, yaw=yaw)
        elif typ == 11:                    # manual: roll pitch yawrate thrust% rate-flag
            roll, pitch, yr, thrust, _rate = struct.unpack("<fffHB", body[:15])
            self._attitude(t, roll, -pitch, yr, thrust)

    def _legacy_rpyt(self, data, t):
        roll, pitch, yr, thrust = struct.unpack("<fffH", bytes(data[:14]))
        self.setpoints += 1
        self._attitude(t, roll, -pitch, yr, thrust)

    def _attitude(self, t, roll, pitch, yr, thrust):
        """RPYT: thrust 0 stops the motors; thrust is refused until a zero-thrust packet arrived
        (the firmware's thrust lock)."""
        f, i = self.f, self.i
        if thrust == 0:
            self.thrust_unlocked = True
        if thrust == 0 or not self.thrust_unlocked:
            f.set_lowlevel(i, t, on=False)
            return
        ax, ay = self._tilt_to_acc(roll, pitch)
        az = G * (thrust / 36000.0 - 1.0)
        f.set_lowlevel(i, t, att=True, a=(ax, ay, az), yawrate=yr)

    def _tilt_to_acc(self, roll, pitch):
        """World-frame horizontal acceleration of a tilt (deg; pitch positive nose up = +x)."""
        yaw = math.radians(self.f.yaw[self.i])
        axb = G * math.tan(math.radians(max(min(pitch, 60.0), -60.0)))
        ayb = -G * math.tan(math.radians(max(min(roll, 60.0), -60.0)))
        c, s = math.cos(yaw), math.sin(yaw)
        return c * axb - s * ayb, s * axb + c * ayb

    def _hl(self, data, t):
        """High-level commander; like the firmware, every command is answered with
        [cmd, byte1, byte2, status]."""
        ret = self._hl_command(bytes(data), t)
        reply = bytes(data[:3]).ljust(3, b"\0") + bytes([ret])
        self.emit(P_HL, 0, reply)

    def _hl_command(self, data, t) -> int:
        """crtp_commander_high_level.c: decode one command and return its result code."""
        cmd, body = data[0], data[1:]
        if cmd == 0:                       # set group mask
            self.group_mask = body[0]
            return 0
        if cmd == 6:                       # define trajectory: id, location, type, offset, n
            tid, location, kind, offset, n = struct.unpack("<BBBIB", body[:8])
            if tid >= N_TRAJECTORIES:
                return errno.ENOEXEC
            self.trajectories[tid] = (location, kind, offset, n)
            return 0
        handler = _HL_COMMANDS.get(cmd)
        if handler is None:
            return errno.ENOEXEC
        if cmd != 3 and not self.f.can_fly()[self.i]:   # blocked by the supervisor (not armed, ...)
            return errno.EBUSY
        group = body[0]
        if group != 0 and not (group & self.group_mask):
            return 0
        return handler(self, body, t)

    def _hl_stop(self, body, t):
        self.f.hl_stop(self.i)
        return 0

    def _hl_takeoff_land(self, body, t, landing, legacy):
        if legacy:                         # group, height, duration
            _, height, dur = struct.unpack("<Bff", body[:9])
            yaw_deg = None
        else:                              # group, height, yaw, useCurrentYaw, duration
            _, height, yaw, use_current, dur = struct.unpack("<BffBf", body[:14])
            yaw_deg = None if use_current else math.degrees(yaw)
        return self._takeoff_land(t, landing, height, yaw_deg, dur)

    def _hl_with_velocity(self, body, t, landing):
        """takeoff / land with velocity: group, height, relative, yaw, useCurrentYaw, velocity."""
        _, height, rel, yaw, use_current, vel = struct.unpack("<BfBfBf", body[:15])
        z = self.f.hl_current(self.i, t)[2]
        if rel:
            height = z - height if landing else z + height
        if vel <= 0:
            vel = self._param_value("hlCommander.vland" if landing else "hlCommander.vtoff", 0.5)
        return self._takeoff_land(t, landing, height, None if use_current else math.degrees(yaw),
                                  abs(height - z) / max(vel, 1e-3))

    def _hl_go_to(self, body, t, v2):
        """go_to (v1; v2 with the linear flag), allowed in any planner state (planner.c)."""
        if v2:
            _, rel, linear, x, y, z, yaw, dur = struct.unpack("<BBBfffff", body[:23])
        else:
            _, rel, x, y, z, yaw, dur = struct.unpack("<BBfffff", body[:22])
            linear = 0
        f, i = self.f, self.i
        target = np.array([x, y, z])
        yaw_deg = math.degrees(yaw)
        if rel:
            cur = f.hl_current(i, t)
            target = target + cur[:3]
            yaw_deg += cur[3]
        f.hl_plan(i, t, target, yaw_deg, dur, linear=bool(linear))
        return 0

    def _hl_spiral(self, body, t):
        """spiral: group, sideways, clockwise, angle, r0, rF, ascent, duration (plan_spiral_from:
        from the last setpoint's position and yaw, in any planner state)."""
        _, sideways, clockwise, angle, r0, rf, dz, dur = struct.unpack("<BBBfffff", body[:23])
        cur = self.f.hl_current(self.i, t)
        c = TR.spiral(cur[:3], cur[3], bool(sideways), bool(clockwise), angle, r0, rf, dz, dur)
        self.f.hl_set(self.i, t, c[None], np.array([max(float(dur), 1e-3)]))
        return 0

    def _hl_start_trajectory(self, body, t, v2):
        if v2:                             # group, relativePosition, relativeYaw, reversed, id, scale
            _, rel, rel_yaw, rev, tid, scale = struct.unpack("<BBBBBf", body[:9])
        else:                              # group, relative, reversed, id, scale
            _, rel, rev, tid, scale = struct.unpack("<BBBBf", body[:8])
            rel_yaw = 0
        return self._start_trajectory(t, bool(rel), bool(rel_yaw), bool(rev), tid, scale)

    def _start_trajectory(self, t, rel, rel_yaw, rev, tid, scale) -> int:
        """Fly a defined trajectory from the trajectory memory. Like the firmware: an undefined id
        or location is a no-op answered 0, a compressed one only runs forward at scale 1 (else
        ENOEXEC). Where the firmware would read past its memory or divide by a zero time scale
        the twin answers ENOEXEC and does not fly."""
        if tid >= N_TRAJECTORIES or self.trajectories[tid] is None:
            return 0
        location, kind, offset, n = self.trajectories[tid]
        if location != 1 or kind not in (TRAJ_POLY4D, TRAJ_COMPRESSED):
            return 0
        mem = self.memory.traj
        if kind == TRAJ_COMPRESSED:
            if scale != 1 or rev:
                return errno.ENOEXEC
            plan = TR.load_compressed(mem, offset)
            rel_yaw = False
        else:
            plan = TR.load_poly4d(mem, offset, n)
            if plan is not None and not (math.isfinite(scale) and scale > 0):
                plan = None
            if plan is not None:
                plan = TR.stretch(*plan, scale)
                if rev:
                    plan = TR.reverse(*plan)
                    rel_yaw = False        # piecewise_eval_reversed shifts, never rotates
        if plan is None:
            return errno.ENOEXEC
        c, d = plan
        shift, rot = np.zeros(3), 0.0
        if rel:                            # shifted so that it starts at the last setpoint
            start = self.f.hl_current(self.i, t)
            first = TR.evaluate(c[:1], np.zeros(1))[0][0]
            shift = start[:3] - first[:3]
            if rel_yaw:
                rot = float(TR.wrap_deg(start[3] - first[3]))
        self.f.hl_set(self.i, t, TR.transform(c, shift, rot), d)
        return 0

    def _param_value(self, name, default):
        idx = T.PARAM_INDEX.get(name)
        return float(self.params[idx]) if idx is not None else default

    def _takeoff_land(self, t, landing, height, yaw_deg, dur) -> int:
        """planner.c: takeoff only from a stopped planner, land from anything but landing."""
        f, i = self.f, self.i
        state = f.hl_state[i]
        if not landing and state in (HL_FLYING, HL_LANDING):
            return 1
        if landing and state == HL_LANDING:
            return 1
        cur = f.hl_current(i, t)
        f.hl_plan(i, t, (cur[0], cur[1], height), cur[3] if yaw_deg is None else yaw_deg, dur,
                  landing=landing)
        return 0

    # -------------------------------------------------------------- supervisor
    def _arm(self, do_arm: bool) -> bool:
        f, i = self.f, self.i
        if do_arm:
            ok = not f.locked[i] and not f.crashed[i]
            if ok and not f.armed[i]:
                self.console(C.READY_TO_FLY)
            if ok:
                f.armed[i] = True
            return ok
        if f.armed[i]:
            self.console(C.DISARMING)
        f.armed[i] = False
        return True

    def _recover(self) -> bool:
        f, i = self.f, self.i
        if f.locked[i] or f.tumbled[i]:    # supervisor.c: no crash recovery while tumbled
            return False
        was = bool(f.crashed[i])
        f.crashed[i] = False
        return was or True

    def emergency_stop(self):
        f, i = self.f, self.i
        f.locked[i] = True
        f.armed[i] = False
        f.hl_stop(i)

    def _supervisor(self, ch, data, t):
        cmd = data[0]
        if ch == 0 and cmd == 0x0C:
            bits = int(self.sim.supervisor_bits()[self.i])
            self.emit(P_SUPERVISOR, 0, struct.pack("<BH", 0x8C, bits))
        elif ch == 1:
            if cmd == 1:
                ok = self._arm(bool(data[1]))
                self.emit(P_SUPERVISOR, 1, bytes([0x81, int(ok), int(self.f.armed[self.i])]))
            elif cmd == 2:
                ok = self._recover()
                self.emit(P_SUPERVISOR, 1, bytes([0x82, int(ok), int(not self.f.crashed[self.i])]))
            elif cmd == 3:
                self.emergency_stop()
            elif cmd == 4:
                self.f.estop_wdt[self.i] = t + ESTOP_WDT_S

    def _loc(self, ch, data, t):
        if ch == 1 and data:
            if data[0] == 3:
                self.emergency_stop()
            elif data[0] == 4:
                self.f.estop_wdt[self.i] = t + ESTOP_WDT_S
            elif data[0] == LH_PERSIST_DATA and len(data) >= 5:
                geo, calib = struct.unpack("<HH", bytes(data[1:5]))
                ok = self.memory.persist_lighthouse(geo, calib)
                self.emit(P_LOC, 1, bytes([LH_PERSIST_DATA, int(ok)]))


# high-level commander commands with a group mask, by command byte (crtp_commander_high_level.c)
_HL_COMMANDS = {
    1: lambda fw, b, t: fw._hl_takeoff_land(b, t, landing=False, legacy=True),
    2: lambda fw, b, t: fw._hl_takeoff_land(b, t, landing=True, legacy=True),
    3: Firmware._hl_stop,
    4: lambda fw, b, t: fw._hl_go_to(b, t, v2=False),
    5: lambda fw, b, t: fw._hl_start_trajectory(b, t, v2=False),
    7: lambda fw, b, t: fw._hl_takeoff_land(b, t, landing=False, legacy=False),
    8: lambda fw, b, t: fw._hl_takeoff_land(b, t, landing=True, legacy=False),
    9: lambda fw, b, t: fw._hl_with_velocity(b, t, landing=False),
    10: lambda fw, b, t: fw._hl_with_velocity(b, t, landing=True),
    11: Firmware._hl_spiral,
    12: lambda fw, b, t: fw._hl_go_to(b, t, v2=True),
    13: lambda fw, b, t: fw._hl_start_trajectory(b, t, v2=True),
}


def _yaw_from_compressed_quat(comp: int) -> float:
    """Yaw (deg) of a quaternion packed by cflib.utils.encoding.compress_quaternion."""
    mask = (1 << 9) - 1
    i_largest = comp >> 30
    sum_squares = 0.0
    q = [0.0] * 4
    for i in range(3, -1, -1):
        if i != i_largest:
            mag = comp & mask
            negbit = (comp >> 9) & 0x1
            comp >>= 10
            q[i] = (1.0 / math.sqrt(2)) * mag / mask
            if negbit:
                q[i] = -q[i]
            sum_squares += q[i] * q[i]
    q[i_largest] = math.sqrt(max(0.0, 1.0 - sum_squares))
    x, y, z, w = q
    return math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))

