"""The CRTP services of one emulated Crazyflie: what crazyflie-firmware answers on each port.

One module per port, as cflib has one per subsystem: log, param, commander (ports 3 and 7),
hl_commander, supervisor, localization, platform (ports 13 and 15), memory, console. Each service
sees one drone through a `DroneContext` (its index in the fleet arrays, its downlink, its memories)
and nothing else of the mock radio. `Firmware.handle(header, data, t)` routes one uplink packet;
`Firmware.log_tick(t, values)` emits the due log blocks. Physics lives in `physics.Fleet` (arrays
over all drones): the services only decode packets and write setpoints / supervisor state there.
Reference for the wire formats: cflib's client side (log.py, param.py, toc.py, commander.py,
high_level_commander.py, supervisor.py, platformservice.py, localization.py, mem/).
"""

from __future__ import annotations

import logging
import struct

from crazyflock.radio import crtp
from crazyflock.radio import toc as T
from crazyflock.radio.crtp import header
from crazyflock.radio.firmware import console as C
from crazyflock.radio.firmware import memory as M
from crazyflock.radio.firmware.commander import Commander
from crazyflock.radio.firmware.health import Health
from crazyflock.radio.firmware.hl_commander import HighLevelCommander
from crazyflock.radio.firmware.localization import Localization
from crazyflock.radio.firmware.log import LogService
from crazyflock.radio.firmware.param import ParamService
from crazyflock.radio.firmware.platform import FIRMWARE_VERSION, Platform
from crazyflock.radio.firmware.supervisor import Supervisor
from crazyflock.radio.firmware.system import SystemCommands
from crazyflock.radio.ratelog import RateLimited

log = logging.getLogger(__name__)
malformed = RateLimited(log)   # a client can send a malformed packet at packet rate
# what a malformed packet raises in a decoder: too short, a missing NUL, bad text, a bad value
MALFORMED = (struct.error, IndexError, ValueError, UnicodeDecodeError, KeyError, OverflowError)


class DroneContext:
    """What one drone's services may touch: `i` (its row in the fleet arrays `f` and the
    supervisor's `timeouts`), `send(header, payload)` (its downlink), `memory()` (its DroneStore,
    kept by the radio across reboots), `later(t, fn)` (run fn at firmware time t) and the
    simulation tick. `alive` turns False when this boot of the firmware ends (power off, reboot)."""

    __slots__ = ("i", "f", "send", "memory", "tick_s", "later", "timeouts", "alive")

    def __init__(self, i: int, fleet, send, memory, tick_s: float, later=None, timeouts=None):
        self.i, self.f, self.send, self.memory, self.tick_s = i, fleet, send, memory, tick_s
        self.later, self.timeouts, self.alive = later, timeouts, True

    def emit(self, port: int, channel: int, payload) -> None:
        self.send(header(port, channel), bytes(payload))

    def console(self, text: str) -> None:
        """Print on the console (CRTP port 0, channel 0), as DEBUG_PRINT does."""
        for pk in C.packets(text):
            self.send(header(crtp.P_CONSOLE, 0), pk)


class Firmware:
    """One drone's services, built at each power-up. Called with the radio lock held."""

    def __init__(self, ctx: DroneContext, boot_t: float, address: int, store: dict | None = None):
        self.ctx, self.boot_t, self.address = ctx, boot_t, address
        self.param = ParamService(ctx, boot_t, address, store)
        self.log = LogService(ctx, boot_t)
        self.commander = Commander(ctx)
        self.hl = HighLevelCommander(ctx, self.param)
        self.supervisor = Supervisor(ctx)
        self.localization = Localization(ctx, self.supervisor)
        self.platform = Platform(ctx, self.supervisor)
        self.health = Health(ctx, self.param)
        self.system = SystemCommands(ctx, self.param, boot_t)
        self._watch_params(boot_t)
        self.mem_service = None     # memory handlers, built on first use of port 4
        self.boot_log_sent = False
        self._ports = {crtp.P_GENERIC: self.commander.generic, crtp.P_LOG: self.log.handle,
                       crtp.P_PARAM: self.param.handle, crtp.P_HL: lambda ch, d, t: self.hl.handle(d, t),
                       crtp.P_COMMANDER: lambda ch, d, t: self.commander.legacy_rpyt(d, t),
                       crtp.P_SUPERVISOR: self.supervisor.handle,
                       crtp.P_LINK: lambda ch, d, t: self.platform.link(ch, d),
                       crtp.P_PLATFORM: self.platform.handle, crtp.P_MEM: lambda ch, d, t: self._mem(ch, d),
                       crtp.P_LOC: self.localization.handle}

    def _watch_params(self, boot_t: float) -> None:
        """The parameters whose write starts something (the Console tab's commands, the health
        tests) or that the supervisor's timeouts read."""
        p, ctx = self.param, self.ctx
        p.watch("health.startPropTest", self.health.request_propeller_test)
        p.watch("health.startBatTest", self.health.request_battery_test)
        p.watch("system.taskDump", self.system.task_dump)
        p.watch("system.assertInfo", self.system.assert_info)
        p.watch("system.storageStats", self.system.storage_stats)
        if ctx.timeouts is not None:
            def limits(v=None, t=None):
                ctx.timeouts.configure(ctx.i, p.value("supervisor.prefltTimeout"),
                                       p.value("supervisor.landedTimeout"))
            p.watch("supervisor.prefltTimeout", limits)
            p.watch("supervisor.landedTimeout", limits)
            limits()
            ctx.timeouts.reset(ctx.i)

    @property
    def params(self) -> list:
        return self.param.values

    @property
    def setpoints(self) -> int:
        return self.commander.setpoints

    def handle(self, hdr: int, data: bytes, t: float) -> None:
        port, ch = crtp.port_channel(hdr)
        if not self.boot_log_sent:
            # The boot log waits for the first client, ahead of anything answered later, as the
            # firmware queues it: system.c's systemInit starts crtp and the console before any
            # link, console.c's consolePutchar hands each line to crtp.c's crtpSendPacket (a
            # 200-packet TX queue; crtpTxTask retries a full radio queue, it drops nothing), and
            # radiolink.c's radiolinkSyslinkDispatch sends one queued packet per packet the nRF
            # forwards (its main.c forwards every one, empty polls too): first in, first out, so
            # an echo sent after a power cycle is answered after the boot log.
            self.boot_log_sent = True
            self.console(C.boot_log_of(self.param.values, FIRMWARE_VERSION.decode(),
                                       (T.FIRMWARE_COMMIT or "unknown")[:12], T.FIRMWARE_LOCAL_REVISION))
        service = self._ports.get(port)
        if service is None:
            return
        try:
            service(ch, data, t)
        except MALFORMED as exc:   # malformed packet: the firmware's decoder would drop it
            malformed(logging.WARNING, "malformed", "drone %d: dropped a malformed packet on port %d "
                      "channel %d (%d bytes: %s): %s: %s", self.ctx.i, port, ch, len(data),
                      bytes(data[:8]).hex(), type(exc).__name__, exc)

    def console(self, text: str) -> None:
        self.ctx.console(text)

    def log_tick(self, t, values) -> None:
        self.log.tick(t, values)

    def set_param(self, full: str, value, t) -> None:
        self.param.set(full, value, t)

    def _mem(self, ch, data):
        if self.mem_service is None:
            self.mem_service = M.MemoryService(self.ctx.memory(), self.address)
        reply = self.mem_service.handle(ch, bytes(data))
        if reply is not None:
            self.ctx.emit(crtp.P_MEM, *reply)
