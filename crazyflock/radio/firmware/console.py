"""The twin's console (CRTP port 0): the text stock crazyflie-firmware prints, and when.

The firmware's DEBUG_PRINT writes "<MODULE>: <text>" into a buffer the radio sends as port-0
packets of up to 30 bytes (a newline flushes a packet). A client that connects after power-up gets
the boot log first; later, the supervisor prints its state changes. Only messages the stock
firmware prints are printed here (its supervisor.c / system.c / deck.c wording); for a low battery
or a commander-watchdog level change the firmware prints nothing, and neither does the twin.
"""

from __future__ import annotations

import numpy as np

from crazyflock.radio import toc as T
from crazyflock.radio.crtp import CRTP_MAX_DATA

CONSOLE_MAX = CRTP_MAX_DATA


def packets(text: str) -> list[bytes]:
    """Split console text as consolePutchar does: a packet ends at a newline or when it is full."""
    out, cur = [], bytearray()
    for b in text.encode("ascii", "replace"):
        cur.append(b)
        if b == 0x0A or len(cur) == CONSOLE_MAX:
            out.append(bytes(cur))
            cur = bytearray()
    if cur:
        out.append(bytes(cur))
    return out


def boot_log(cpu_id: tuple[int, int, int], flash_kb: int, version: str, revision: str, decks: list[str],
             estimator: str, controller: str, local_revision: str = "0") -> str:
    """What a Crazyflie 2.1 prints from power-up to the stabilizer loop (system.c, deck.c, ...).
    `cpu_id` is (id0, id1, id2) as the cpu.* params report it; `revision` (12 hex digits) and
    `local_revision` (commits since `version`'s tag) name the build; `decks` the fitted decks'
    drivers."""
    lines = ["SYS: ----------------------------",
             "SYS: Crazyflie 2.1 is up and running!",
             f"SYS: Build {local_revision}:{revision} ({version}) CLEAN",
             f"SYS: I am 0x{cpu_id[2]:08X}{cpu_id[1]:08X}{cpu_id[0]:08X} and I have {flash_kb}KB of flash!",
             "CFGBLK: v1, verification [OK]",
             f"DECK_CORE: {len(decks)} deck(s) found"]
    lines += [f"DECK_CORE: Calling INIT on driver {name} for deck {k}" for k, name in enumerate(decks)]
    lines += ["IMU: BMI088: Using I2C interface.",
              "IMU: BMI088 Gyro connection [OK].",
              "IMU: BMI088 Accel connection [OK]",
              "IMU: BMP388 I2C connection [OK]",
              f"ESTIMATOR: Using {estimator} estimator",
              f"CONTROLLER: Using {controller} controller",
              "SYS: About to run tests in system.c.",
              "EEPROM: I2C connection [OK].",
              "STORAGE: Storage check [OK]."]
    lines += [f"DECK_CORE: Deck {k} test [OK]." for k in range(len(decks))]
    lines += ["SYS: Self test passed!",
              "STAB: Wait for sensor calibration...",
              "STAB: Starting stabilizer loop"]
    return "".join(line + "\n" for line in lines)


def boot_log_of(values: list, version: str, revision: str, local_revision: str = "0") -> str:
    """The boot log of a drone whose parameters hold `values` (cpu id, flash, decks, estimator,
    controller), running firmware `version` built from `revision`."""
    def p(name):
        return values[T.PARAM_INDEX[name]]
    ids = tuple(int(p(f"cpu.id{k}")) for k in range(3))
    decks = [d.name for d in T.PARAM_TOC if d.group == "deck" and p(d.full)]
    est = {1: "Complementary (1)", 2: "Kalman (2)"}.get(int(p("stabilizer.estimator")), "Kalman (2)")
    ctrl = {1: "PID (1)", 2: "Mellinger (2)", 3: "INDI (3)", 4: "Brescianini (4)", 5: "Lee (5)"}.get(
        int(p("stabilizer.controller")), "PID (1)")
    return boot_log(ids, int(p("cpu.flash")), version, revision, decks, est, ctrl, local_revision)


# supervisor.c's wording for the state changes the twin has
READY_TO_FLY = "SUP: Ready to fly\n"
DISARMING = "SUP: Disarming\n"
LOCKED = "SUP: Locked, reboot required\n"
CRASHED = "SUP: Crashed, recovery required\n"


class EventWatch:
    """Finds, for the whole fleet at once, the drones whose supervisor just locked or crashed (a
    watchdog timeout, an emergency stop, an impact), so the radio prints their messages."""

    def __init__(self):
        self.locked = np.zeros(0, bool)
        self.crashed = np.zeros(0, bool)

    def poll(self, fleet) -> list[tuple[int, str]]:
        n = fleet.locked.shape[0]
        if self.locked.shape[0] != n:     # a drone was added: it starts from its own state
            self.locked = np.concatenate([self.locked, fleet.locked[self.locked.shape[0]:]])
            self.crashed = np.concatenate([self.crashed, fleet.crashed[self.crashed.shape[0]:]])
        new_lock = fleet.locked & ~self.locked
        new_crash = fleet.crashed & ~self.crashed
        self.locked = fleet.locked.copy()
        self.crashed = fleet.crashed.copy()
        if not (new_lock.any() or new_crash.any()):
            return []
        return ([(int(i), LOCKED) for i in np.flatnonzero(new_lock)]
                + [(int(i), CRASHED) for i in np.flatnonzero(new_crash)])
