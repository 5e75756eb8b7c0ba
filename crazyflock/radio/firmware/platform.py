"""CRTP ports 13 and 15: the platform service (platformservice.c: protocol / firmware version,
device type, legacy arming) and the link service (echo, source, sink)."""

from __future__ import annotations

from crazyflock.radio import toc as T
from crazyflock.radio.crtp import CRTP_MAX_DATA, P_LINK, P_PLATFORM

PROTOCOL_VERSION = 12         # supervisor port, current generic-commander types, v2 TOCs
# V_STAG of the firmware tree the TOC was generated from (firmware_toc.json's describe): the
# twin models that build's behaviour (e.g. 2026.08's PID reset on a setpoint-mode change)
FIRMWARE_VERSION = T.FIRMWARE_TAG.encode()
DEVICE_TYPE = b"CF21"


class Platform:
    """One drone's platform and link services; arming goes to its supervisor."""

    def __init__(self, ctx, supervisor):
        self.ctx, self.supervisor = ctx, supervisor

    def link(self, ch, data):
        if ch == 0:            # echo (cflib latency ping)
            self.ctx.emit(P_LINK, 0, data)
        elif ch == 1:          # source: magic string tells cflib to ask the protocol version
            self.ctx.emit(P_LINK, 1, b"Bitcraze Crazyflie".ljust(CRTP_MAX_DATA, b"\0")[:CRTP_MAX_DATA])
        # ch 2: sink

    def handle(self, ch, data, t):
        emit = self.ctx.emit
        if ch == 1:            # version
            cmd = data[0]
            if cmd == 0:
                emit(P_PLATFORM, 1, bytes([0, PROTOCOL_VERSION]))
            elif cmd == 1:
                emit(P_PLATFORM, 1, bytes([1]) + FIRMWARE_VERSION[:29])
            elif cmd == 2:
                emit(P_PLATFORM, 1, bytes([2]) + DEVICE_TYPE)
        elif ch == 0:          # platform commands (legacy arming / recovery)
            cmd = data[0]
            if cmd == 1:
                self.supervisor.arm(bool(data[1]))
            elif cmd == 2:
                self.supervisor.recover()
