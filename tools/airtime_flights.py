"""The shipped flights in lockstep dry runs, with each Crazyradio's airtime (docs/radio.md, "Airtime").

    .venv/bin/python tools/airtime_flights.py [--tps TPS] [FLIGHT ...]   # default: flights/*.yaml

Each flight is flown as `crazyflock fly FLIGHT --dry-run --lockstep` flies it: on the flight
file's own airtime (`dry_run.crazyradio_tps`, 500 by default) unless `--tps` gives another figure
for every file (0: off, every link its own radio). Prints per flight the airtime flown, the
station's verdict (exit code, completed, reason), the state packets it lost, dmin, the packets the
airtime model refused each way, the uplink packets it carried late (on owed airtime) and the
downlink packets that waited in the firmware's TX queue for a transaction. Nothing
is written outside a temporary folder.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

from crazyflock import cli
from crazyflock.commands import fly as fly_cmd

ROOT = Path(__file__).resolve().parents[1]


def flown(flight: Path, tps: float | None, log_dir: Path) -> tuple[dict, list, int, float]:
    """(summary.json, refused [up, down], [uplink carried late, downlink queued late],
    transactions/s flown)."""
    radios = []
    real = fly_cmd.dry_run_radio

    def radio_with(fl, **kw):
        radio = real(fl, **kw)
        if tps is not None:
            radio.transport.set_airtime(tps or None, radio.tick_s)
        radios.append(radio)
        return radio

    fly_cmd.dry_run_radio = radio_with
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            cli.main(["fly", str(flight), "--dry-run", "--lockstep", "--no-rerun-save",
                      "--log-dir", str(log_dir)])
    except SystemExit:
        pass
    finally:
        fly_cmd.dry_run_radio = real
    air = radios[0].transport.airtime if radios else None
    flown_tps = air.per_tick / air.tick_s if air else float("nan")
    return (json.loads((log_dir / "summary.json").read_text()), air.refused if air else [0, 0],
            [air.late, air.late_down] if air else [0, 0], flown_tps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flights", nargs="*", type=Path)
    ap.add_argument("--tps", type=float, default=None,
                    help="transactions per second per Crazyradio for every file (0: off; "
                         "default: each file's dry_run.crazyradio_tps)")
    args = ap.parse_args(argv)
    flights = args.flights or sorted((ROOT / "flights").glob("*.yaml"))
    which = "each file's dry_run.crazyradio_tps" if args.tps is None else f"--tps {args.tps:g}"
    print(f"airtime per Crazyradio: {which}; lockstep dry runs\n")
    print("| flight | tps | exit | completed | reason | state packets lost | dmin m | "
          "refused up / down | late up / down |")
    print("|---|---|---|---|---|---|---|---|---|")
    for flight in flights:
        with tempfile.TemporaryDirectory(prefix="airtime_") as tmp:
            s, refused, late, tps = flown(flight, args.tps, Path(tmp) / "log")
        print(f"| {flight.stem} | {tps:g} | {s.get('exit_code')} | {s.get('completed')} | "
              f"{s.get('reason')} | {s.get('packets_lost')} of {s.get('packets_sent', '?')} | "
              f"{s.get('dmin')} | {refused[0]} / {refused[1]} | {late[0]} / {late[1]} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
