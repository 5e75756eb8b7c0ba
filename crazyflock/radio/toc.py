"""The log and param tables of contents, with crazyflie-firmware's names and types.

Only what the simulation can give a meaning to is listed: what a flocking flight reads and
sets, plus the groups cflib's own examples touch. Each log variable has a vectorized getter
`fn(sim) -> (N,)` over all drones (`sim` is the MockRadio's `_Sim`), so one tick evaluates each
variable in use once for the whole fleet. The TOC CRC is a CRC32 of the serialized items, so
it changes exactly when the table changes -- which is what cflib's TOC cache needs.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

# log types: firmware LOG_UINT8 .. LOG_FP16 ids, as cflib's LogTocElement.types
LOG_TYPES = {"uint8_t": (1, "B"), "uint16_t": (2, "H"), "uint32_t": (3, "I"), "int8_t": (4, "b"),
             "int16_t": (5, "h"), "int32_t": (6, "i"), "float": (7, "f"), "FP16": (8, "e")}
LOG_TYPE_BY_ID = {v[0]: (k, v[1]) for k, v in LOG_TYPES.items()}
LOG_SIZE = {1: 1, 2: 2, 3: 4, 4: 1, 5: 2, 6: 4, 7: 4, 8: 2}
INT_RANGE = {"B": (0, 255), "H": (0, 65535), "I": (0, 2**32 - 1), "b": (-128, 127),
             "h": (-32768, 32767), "i": (-2**31, 2**31 - 1)}
# param types: firmware PARAM_UINT8 .. ids, as cflib's ParamTocElement.types
PARAM_TYPES = {"uint8_t": (0x08, "B"), "uint16_t": (0x09, "H"), "uint32_t": (0x0A, "I"),
               "int8_t": (0x00, "b"), "int16_t": (0x01, "h"), "int32_t": (0x02, "i"),
               "float": (0x06, "f")}
PARAM_RO = 0x40


@dataclass(frozen=True)
class LogVar:
    group: str
    name: str
    ctype: str
    fn: Callable


@dataclass(frozen=True)
class ParamVar:
    group: str
    name: str
    ctype: str
    default: float
    ro: bool = False

    @property
    def full(self):
        return f"{self.group}.{self.name}"


def _ax(col, axis, scale=1.0):
    return lambda s: getattr(s.f, col)[:, axis] * scale


def _build_log():
    L = []
    add = lambda g, n, t, fn: L.append(LogVar(g, n, t, fn))  # noqa: E731
    for i, a in enumerate("xyz"):
        add("stateEstimate", a, "float", _ax("est_p", i))
    for i, a in enumerate("xyz"):
        add("stateEstimate", "v" + a, "float", _ax("est_v", i))
    for i, a in enumerate("xyz"):
        add("stateEstimate", "a" + a, "float", _ax("acc", i, 1 / 9.81))
    add("stateEstimate", "roll", "float", lambda s: s.f.attitude_deg()[0])
    add("stateEstimate", "pitch", "float", lambda s: s.f.attitude_deg()[1])
    add("stateEstimate", "yaw", "float", lambda s: s.f.yaw)
    for i, a in enumerate(("qx", "qy", "qz", "qw")):
        add("stateEstimate", a, "float", lambda s, i=i: s.f.quaternion()[:, i])
    for i, a in enumerate("xyz"):
        add("stateEstimateZ", a, "int16_t", _ax("est_p", i, 1000.0))
    for i, a in enumerate("xyz"):
        add("stateEstimateZ", "v" + a, "int16_t", _ax("est_v", i, 1000.0))
    add("stateEstimateZ", "rateYaw", "int16_t", lambda s: s.f.yawrate * 17.453)  # mrad/s
    add("stabilizer", "roll", "float", lambda s: s.f.attitude_deg()[0])
    add("stabilizer", "pitch", "float", lambda s: -s.f.attitude_deg()[1])  # legacy sign
    add("stabilizer", "yaw", "float", lambda s: s.f.yaw)
    add("stabilizer", "thrust", "float", lambda s: s.f.thrust())
    add("stabilizer", "intToOut", "uint32_t", lambda s: np.full(s.f.n, 1000.0))
    for i, a in enumerate("xyz"):
        add("ctrltarget", a, "float", _ax("cmd_p", i))
    for i, a in enumerate("xyz"):
        add("ctrltarget", "v" + a, "float", _ax("cmd_v", i))
    for i, a in enumerate("XYZ"):
        add("posCtl", "target" + a, "float", _ax("cmd_p", i))
    for i, a in enumerate("XYZ"):
        add("posCtl", "targetV" + a, "float", _ax("cmd_v", i))
    for i, a in enumerate("xyz"):
        add("acc", a, "float", lambda s, i=i: (s.f.acc[:, i] + (9.81 if i == 2 else 0.0)
                                               * (s.f.motors | (s.f.p[:, 2] <= 0))) / 9.81)
    add("gyro", "x", "float", lambda s: np.zeros(s.f.n))
    add("gyro", "y", "float", lambda s: np.zeros(s.f.n))
    add("gyro", "z", "float", lambda s: s.f.yawrate)
    add("baro", "asl", "float", lambda s: s.f.p[:, 2] + 30.0)
    add("baro", "pressure", "float", lambda s: 1009.5 - 0.12 * s.f.p[:, 2])
    add("baro", "temp", "float", lambda s: np.full(s.f.n, 24.0))
    for i, a in enumerate(("varPX", "varPY", "varPZ")):
        add("kalman", a, "float", _ax("var", i))
    for i, a in enumerate(("stateX", "stateY", "stateZ")):
        add("kalman", a, "float", _ax("est_p", i))
    add("kalman", "inFlight", "uint8_t", lambda s: s.f.flying.astype(float))
    add("pm", "vbat", "float", lambda s: s.f.vbat)
    add("pm", "vbatMV", "uint16_t", lambda s: s.f.vbat * 1000.0)
    add("pm", "state", "int8_t", lambda s: s.pm_state())
    add("pm", "batteryLevel", "uint8_t", lambda s: s.battery_level())
    add("pm", "chargeCurrent", "float", lambda s: np.zeros(s.f.n))
    add("pm", "extVbat", "float", lambda s: np.zeros(s.f.n))
    for k in range(1, 5):
        add("motor", f"m{k}", "uint16_t", lambda s: s.f.thrust())
    add("supervisor", "info", "uint16_t", lambda s: s.supervisor_bits())
    add("sys", "canfly", "uint8_t", lambda s: s.can_fly().astype(float))
    add("sys", "isFlying", "uint8_t", lambda s: s.f.flying.astype(float))
    add("sys", "isTumbled", "uint8_t", lambda s: np.zeros(s.f.n))
    add("lighthouse", "status", "uint8_t", lambda s: np.where(s.f.lh_out, 0.0, 2.0))
    add("lighthouse", "bsActive", "uint16_t", lambda s: np.where(s.f.lh_out, 0.0, 3.0))
    add("lighthouse", "bsReceive", "uint16_t", lambda s: np.where(s.f.lh_out, 0.0, 3.0))
    add("lighthouse", "bsCalVal", "uint16_t", lambda s: np.full(s.f.n, 3.0))
    add("lighthouse", "bsGeoVal", "uint16_t", lambda s: np.full(s.f.n, 3.0))
    add("lighthouse", "posRt", "float", lambda s: np.where(s.f.lh_out, 0.0, 120.0))
    add("lighthouse", "estBs0Rt", "float", lambda s: np.where(s.f.lh_out, 0.0, 60.0))
    add("lighthouse", "estBs1Rt", "float", lambda s: np.where(s.f.lh_out, 0.0, 60.0))
    add("radio", "rssi", "uint8_t", lambda s: np.full(s.f.n, 40.0))
    add("radio", "isConnected", "uint8_t", lambda s: s.connected.astype(float))
    add("crtp", "rxRate", "uint16_t", lambda s: s.rx_rate)
    add("crtp", "txRate", "uint16_t", lambda s: s.tx_rate)
    add("sys", "armed", "uint8_t", lambda s: s.f.armed.astype(float))
    add("health", "motorPass", "uint8_t", lambda s: np.full(s.f.n, 15.0))
    return L


def _build_params():
    P = []
    add = lambda g, n, t, d, ro=False: P.append(ParamVar(g, n, t, d, ro))  # noqa: E731
    add("kalman", "resetEstimation", "uint8_t", 0)
    for a in ("X", "Y", "Z", "Yaw"):
        add("kalman", "initial" + a, "float", 0.0)
    add("kalman", "pNAcc_xy", "float", 0.5)
    add("kalman", "pNAcc_z", "float", 1.0)
    add("kalman", "pNVel", "float", 0.0)
    add("kalman", "pNPos", "float", 0.0)
    add("kalman", "pNAtt", "float", 0.0)
    add("kalman", "mNBaro", "float", 2.0)
    add("kalman", "mNGyro_rollpitch", "float", 0.1)
    add("kalman", "mNGyro_yaw", "float", 0.1)
    add("kalman", "maxPos", "float", 100.0)
    add("kalman", "maxVel", "float", 10.0)
    add("kalman", "robustTdoa", "uint8_t", 0)
    add("stabilizer", "estimator", "uint8_t", 2)
    add("stabilizer", "controller", "uint8_t", 1)
    add("stabilizer", "stop", "uint8_t", 0)
    add("commander", "enHighLevel", "uint8_t", 1)
    add("flightmode", "stabModeRoll", "uint8_t", 1)
    add("flightmode", "stabModePitch", "uint8_t", 1)
    add("flightmode", "stabModeYaw", "uint8_t", 0)
    add("hlCommander", "vtoff", "float", 0.5)
    add("hlCommander", "vland", "float", 0.2)
    add("supervisor", "tmblChckEn", "uint8_t", 1)
    add("supervisor", "prefCheck", "uint8_t", 1)
    add("pm", "lowVoltage", "float", 3.2)
    add("pm", "criticalLowVoltage", "float", 3.0)
    add("led", "bitmask", "uint8_t", 0)
    for d in ("bcLighthouse4", "bcFlow2", "bcZRanger2", "bcMultiranger", "bcLedRing", "bcAI",
              "bcUSD", "bcLoco", "bcBuzzer", "bcActiveMarker"):
        add("deck", d, "uint8_t", 1 if d == "bcLighthouse4" else 0, True)
    add("lighthouse", "method", "uint8_t", 1)
    add("lighthouse", "systemType", "uint8_t", 2)
    add("lighthouse", "bsAvailable", "uint16_t", 3, True)
    add("lighthouse", "sweepStd", "float", 0.0004)
    add("lighthouse", "sweepStd2", "float", 0.001)
    add("lighthouse", "lh2maxRate", "uint16_t", 50)
    for ax in ("roll", "pitch", "yaw"):
        kp, ki, kd = (6.0, 3.0, 0.0) if ax != "yaw" else (6.0, 1.0, 0.35)
        add("pid_attitude", f"{ax}_kp", "float", kp)
        add("pid_attitude", f"{ax}_ki", "float", ki)
        add("pid_attitude", f"{ax}_kd", "float", kd)
    add("pid_attitude", "yawMaxDelta", "float", 0.0)
    for ax in ("roll", "pitch", "yaw"):
        kp, ki, kd = (250.0, 500.0, 2.5) if ax != "yaw" else (120.0, 16.7, 0.0)
        add("pid_rate", f"{ax}_kp", "float", kp)
        add("pid_rate", f"{ax}_ki", "float", ki)
        add("pid_rate", f"{ax}_kd", "float", kd)
    for a in "xyz":
        add("posCtlPid", f"{a}Kp", "float", 2.0)
        add("posCtlPid", f"{a}Ki", "float", 0.5 if a == "z" else 0.0)
        add("posCtlPid", f"{a}Kd", "float", 0.0)
    add("posCtlPid", "thrustBase", "uint16_t", 36000)
    add("posCtlPid", "thrustMin", "uint16_t", 20000)
    add("posCtlPid", "rLimit", "float", 20.0)
    add("posCtlPid", "pLimit", "float", 20.0)
    add("posCtlPid", "xyVelMax", "float", 1.0)
    add("posCtlPid", "zVelMax", "float", 1.0)
    for a in ("vx", "vy", "vz"):
        add("velCtlPid", f"{a}Kp", "float", 25.0)
        add("velCtlPid", f"{a}Ki", "float", 15.0 if a == "vz" else 1.0)
        add("velCtlPid", f"{a}Kd", "float", 0.0)
    add("velCtlPid", "vxKFF", "float", 0.0)
    add("velCtlPid", "vyKFF", "float", 0.0)
    add("motorPowerSet", "enable", "uint8_t", 0)
    for k in range(1, 5):
        add("motorPowerSet", f"m{k}", "uint16_t", 0)
    add("locSrv", "extPosStdDev", "float", 0.01)
    add("locSrv", "extQuatStdDev", "float", 4.5e-3)
    add("cpu", "flash", "uint16_t", 1024, True)
    add("cpu", "id0", "uint32_t", 0, True)
    add("cpu", "id1", "uint32_t", 0, True)
    add("cpu", "id2", "uint32_t", 0, True)
    add("firmware", "revision0", "uint32_t", 0x4D6F636B, True)
    add("firmware", "revision1", "uint16_t", 0x2025, True)
    add("firmware", "modified", "uint8_t", 0, True)
    add("system", "selftestPassed", "uint8_t", 1, True)
    add("system", "forceArm", "uint8_t", 0)
    add("sound", "effect", "uint8_t", 0)
    return P


LOG_TOC: list[LogVar] = _build_log()
PARAM_TOC: list[ParamVar] = _build_params()
PARAM_INDEX = {p.full: i for i, p in enumerate(PARAM_TOC)}
LOG_INDEX = {f"{v.group}.{v.name}": i for i, v in enumerate(LOG_TOC)}


def log_item(i: int) -> bytes:
    v = LOG_TOC[i]
    return bytes([LOG_TYPES[v.ctype][0]]) + f"{v.group}\0{v.name}\0".encode()


def param_item(i: int) -> bytes:
    p = PARAM_TOC[i]
    meta = PARAM_TYPES[p.ctype][0] | (PARAM_RO if p.ro else 0)
    return bytes([meta]) + f"{p.group}\0{p.name}\0".encode()


def _crc(items) -> int:
    return zlib.crc32(b"crazyflock-toc-v1" + b"".join(struct.pack("<H", len(x)) + x for x in items))


LOG_CRC = _crc(log_item(i) for i in range(len(LOG_TOC)))
PARAM_CRC = _crc(param_item(i) for i in range(len(PARAM_TOC)))

for _i in range(len(LOG_TOC)):      # every item must fit one CRTP packet (30 bytes)
    assert 3 + len(log_item(_i)) <= 30, LOG_TOC[_i]
for _i in range(len(PARAM_TOC)):
    assert 3 + len(param_item(_i)) <= 30, PARAM_TOC[_i]
assert LOG_CRC != PARAM_CRC


def pack_value(fmt: str, value: float) -> bytes:
    """Cast a float to a log/param wire type the way the firmware's casts do (saturating ints)."""
    if fmt in INT_RANGE:
        lo, hi = INT_RANGE[fmt]
        v = value if value == value else 0.0
        return struct.pack("<" + fmt, int(min(max(round(v), lo), hi)))
    return struct.pack("<" + fmt, float(value))
