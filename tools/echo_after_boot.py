"""What comes before a Crazyflie's first echo reply after a power cycle: the one check that settles
whether the firmware queues its boot log ahead of it (docs/radio.md, "Console queue after a power
cycle": the twin does, as the firmware's source reads; cflib's sys_test response-time and
power-switch tests assume it does not).

    .venv/bin/python tools/echo_after_boot.py radio://0/80/2M/E7E7E7E7E7   # a real Crazyflie
    .venv/bin/python tools/echo_after_boot.py --sitl                        # the twin, to compare

Power-cycles the drone's STM with cflib's PowerSwitch (as the rig's restart_devices does), waits
--wait s (2, as test_power_switch), opens a raw link (cflib.crtp.get_link_driver, no Crazyflie
object, as the rig), sends one link-service echo carrying a marker, then reads every packet until
its reply, and prints the packets before the reply by CRTP port (the console's text shown), the
reply's time after the send, and what that says. `--sitl` runs the same against `crazyflock sitl
--n 1` over UDP. Nothing is flown: the motors are never armed.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from collections import Counter

ECHO_MARK = b"crazyflock-echo"
PORT_NAMES = {0: "console", 2: "param", 3: "commander", 5: "log", 13: "platform", 15: "link"}


def power_cycle(uri: str, off_s: float = 1.0) -> None:
    """STM off, `off_s`, STM on: the rig's restart_devices (cflib.utils.power_switch)."""
    from cflib.utils.power_switch import PowerSwitch

    for up in (False, True):
        s = PowerSwitch(uri)
        (s.stm_power_up if up else s.stm_power_down)()
        s.close()
        if not up:
            time.sleep(off_s)


def packets_before_echo(uri: str, timeout: float) -> tuple[list, float | None]:
    """[(port, channel, data)] received before the echo's reply, and the reply's time after the
    send (None: no reply within `timeout`)."""
    import cflib.crtp
    from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

    link = cflib.crtp.get_link_driver(uri)
    if link is None:
        raise SystemExit(f"echo_after_boot: {uri}: no cflib driver for this URI")
    try:
        pk = CRTPPacket()
        pk.set_header(CRTPPort.LINKCTRL, 0)
        pk.data = ECHO_MARK
        t0 = time.monotonic()
        link.send_packet(pk)
        before = []
        while time.monotonic() - t0 < timeout:
            got = link.receive_packet(0.1)
            if got is None:
                continue
            if got.port == CRTPPort.LINKCTRL and got.channel == 0 and bytes(got.data) == ECHO_MARK:
                return before, time.monotonic() - t0
            before.append((got.port, got.channel, bytes(got.data)))
        return before, None
    finally:
        link.close()


def report(uri: str, before: list, reply_s: float | None) -> int:
    ports = Counter(PORT_NAMES.get(p, str(p)) for p, _, _ in before)
    print(f"{uri}: {len(before)} packet(s) before the echo's reply"
          + (f" ({', '.join(f'{n} {k}' for k, n in ports.items())})" if before else ""))
    console = "".join(d.decode(errors="replace") for p, _, d in before if p == 0)
    for line in console.splitlines()[:6]:
        print(f"  console: {line}")
    if console.count("\n") > 6:
        print(f"  console: ... ({console.count(chr(10))} lines in all)")
    if reply_s is None:
        print("no reply: the drone did not answer the echo")
        return 1
    print(f"reply {reply_s * 1000.0:.1f} ms after the send (read as it came; the rig reads one "
          f"packet per ~1.1 ms loop turn: ~{(len(before) + 1) * 1.1:.0f} ms there)")
    if ports.get("console", 0) > 8:
        print("the boot log came first: the firmware queued it ahead of the echo (the twin's "
              "behaviour); cflib's response-time and power-switch rig tests cannot pass on this drone")
    else:
        print("the echo came (almost) first: the drone did not hold its boot log ahead of it; "
              "the twin's console queue after a power cycle is then wrong (docs/radio.md)")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("uri", nargs="?", help="the drone's URI (radio://...; udp:// for a SITL)")
    ap.add_argument("--sitl", action="store_true", help="start `crazyflock sitl --n 1` and ask it")
    ap.add_argument("--port", type=int, default=27950, help="the SITL's UDP port (with --sitl)")
    ap.add_argument("--wait", type=float, default=2.0, help="s between power-up and the echo (2)")
    ap.add_argument("--timeout", type=float, default=2.0, help="s to wait for the reply (2)")
    args = ap.parse_args(argv)
    if (args.uri is None) == (not args.sitl):
        ap.error("give a URI or --sitl")
    import cflib.crtp

    cflib.crtp.init_drivers()
    sitl = None
    if args.sitl:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from cflib_systest import start_sitl

        sitl = start_sitl(1, args.port)
        args.uri = f"udp://127.0.0.1:{args.port}"
    try:
        power_cycle(args.uri)
        time.sleep(args.wait)
        before, reply_s = packets_before_echo(args.uri, args.timeout)
    finally:
        if sitl is not None:
            sitl.send_signal(signal.SIGINT)
            sitl.wait(10)
    return report(args.uri, before, reply_s)


if __name__ == "__main__":
    sys.exit(main())
