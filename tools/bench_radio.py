"""Benchmark the mock radio: link opening (cold vs cached TOC) and a six-drone 100 Hz stream.

    .venv/bin/python tools/bench_radio.py [--n 6] [--seconds 10] [--rate 100] [--repeat 3] [--no-udp]

For each transport (in-process driver, then UDP SITL served from this process) it prints:
time for Swarm.open_links() and until every drone's params are read, with an empty TOC cache
and then with the cache it filled (ratio side by side); then, with every drone streaming a
6-float stateEstimate log block at 10 ms while one thread sends velocity setpoints to all at
--rate Hz: achieved log rate, setpoints sent and received by the firmware, all uplink packets
(incl. cflib's 10 Hz pings) per drone, log periods missed, packets lost, and CPU (whole process --
cflib + sender + simulation -- and the simulation thread alone) as a percentage of one core. First,
the flight model's cost per tick with the numba kernel and with its numpy reference, side by side.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cflib.crtp  # noqa: E402
from cflib.crazyflie.log import LogConfig  # noqa: E402
from cflib.crazyflie.swarm import CachedCfFactory, Swarm  # noqa: E402

from crazyflock.radio import MockRadio  # noqa: E402
from crazyflock.radio.udp import SitlServer  # noqa: E402


def cpu():
    t = os.times()
    return t.user + t.system


def open_swarm(uris, cache):
    swarm = Swarm(uris, factory=CachedCfFactory(rw_cache=cache))
    t0 = time.perf_counter()
    swarm.open_links()
    t_open = time.perf_counter() - t0
    swarm.parallel_safe(lambda scf: scf.wait_for_params())
    t_full = time.perf_counter() - t0
    return swarm, t_open, t_full


def stream(swarm, radio, uris, seconds, rate):
    scfs = [swarm._cfs[u] for u in uris]   # Swarm keeps its SyncCrazyflies keyed by URI
    counts = {u: 0 for u in uris}
    gaps = {u: 0 for u in uris}
    last_ts = {}

    def on_log(uri):
        def cb(ts, data, lc):
            counts[uri] += 1
            if uri in last_ts and ts - last_ts[uri] > 10:
                gaps[uri] += (ts - last_ts[uri]) // 10 - 1
            last_ts[uri] = ts
        return cb

    blocks = []
    for u, scf in zip(uris, scfs):
        lc = LogConfig("state", 10)
        for v in ("x", "y", "z", "vx", "vy", "vz"):
            lc.add_variable("stateEstimate." + v, "float")
        scf.cf.log.add_config(lc)
        lc.data_received_cb.add_callback(on_log(u))
        blocks.append(lc)
        scf.cf.supervisor.send_arming_request(True)
    for lc in blocks:
        lc.start()
    time.sleep(0.5)
    sent = {u: 0 for u in uris}
    stop = threading.Event()

    def sender():
        k = 0
        t0 = time.monotonic()
        while not stop.is_set():
            vz = 0.3 if time.monotonic() - t0 < 1.0 else 0.0
            for u, scf in zip(uris, scfs):
                scf.cf.commander.send_velocity_world_setpoint(0.1, 0.0, vz, 0.0)
                sent[u] += 1
            k += 1
            time.sleep(max(0.0, t0 + k / rate - time.monotonic()))

    c0 = {u: radio.counters(radio_uri) for u, radio_uri in zip(uris, radio.uris())}
    n0 = dict(counts)
    g0 = dict(gaps)
    s_cpu0, p_cpu0, t0 = radio.sim_cpu_seconds(), cpu(), time.perf_counter()
    th = threading.Thread(target=sender, daemon=True)
    th.start()
    time.sleep(seconds)
    stop.set()
    th.join()
    span = time.perf_counter() - t0
    s_cpu1, p_cpu1 = radio.sim_cpu_seconds(), cpu()
    c1 = {u: radio.counters(radio_uri) for u, radio_uri in zip(uris, radio.uris())}
    for lc in blocks:
        lc.stop()
    res = []
    for u in uris:
        handled = c1[u]["handled"] - c0[u]["handled"]     # all uplink, incl. cflib's 10 Hz pings
        setpoints = c1[u]["setpoints"] - c0[u]["setpoints"]
        res.append(dict(uri=u, log_hz=(counts[u] - n0[u]) / span, sent_hz=sent[u] / span,
                        setpoint_hz=setpoints / span, handled_hz=handled / span, missed=gaps[u] - g0[u],
                        lost=(c1[u]["lost_up"] - c0[u]["lost_up"])
                        + (c1[u]["lost_down"] - c0[u]["lost_down"])))
    proc_pct = 100.0 * (p_cpu1 - p_cpu0) / span
    sim_pct = None if s_cpu0 is None else 100.0 * (s_cpu1 - s_cpu0) / span
    return res, proc_pct, sim_pct, span


def bench(label, radio, uris, args):
    cold, warm = [], []
    for _ in range(args.repeat):       # median of a few: the machine is shared
        cache = tempfile.mkdtemp(prefix="bench_radio_toc_")
        swarm, o, f = open_swarm(uris, cache)
        cold.append((o, f))
        swarm.close_links()
        time.sleep(0.2)
        swarm, o, f = open_swarm(uris, cache)
        warm.append((o, f))
        swarm.close_links()
        time.sleep(0.2)
    med = lambda xs, k: statistics.median(x[k] for x in xs)  # noqa: E731
    cold_open, cold_full, warm_open, warm_full = med(cold, 0), med(cold, 1), med(warm, 0), med(warm, 1)
    swarm, _, _ = open_swarm(uris, cache)
    print(f"\n[{label}] {len(uris)} links, median of {args.repeat}   open_links (TOCs)   +params read")
    print(f"  cold TOC cache      {cold_open:8.3f} s   {cold_full:8.3f} s")
    print(f"  cached TOC          {warm_open:8.3f} s   {warm_full:8.3f} s")
    print(f"  cold / cached       {cold_open / warm_open:8.1f} x   {cold_full / warm_full:8.1f} x")
    res, proc_pct, sim_pct, span = stream(swarm, radio, uris, args.seconds, args.rate)
    swarm.close_links()
    print(f"  streaming {span:.1f} s: 6-float log @10 ms + velocity setpoints @{args.rate:g} Hz")
    print(f"  {'drone':28s} {'log Hz':>7s} {'setpt sent':>10s} {'setpt recv':>10s} {'all up Hz':>9s} "
          f"{'log missed':>10s} {'lost':>5s}")
    for r in res:
        print(f"  {r['uri']:28s} {r['log_hz']:7.1f} {r['sent_hz']:10.1f} {r['setpoint_hz']:10.1f} "
              f"{r['handled_hz']:9.1f} {r['missed']:10d} {r['lost']:5d}")
    print(f"  median log rate {statistics.median(r['log_hz'] for r in res):.1f} Hz, "
          f"min {min(r['log_hz'] for r in res):.1f} Hz; total lost {sum(r['lost'] for r in res)}")
    sim_txt = "n/a" if sim_pct is None else f"{sim_pct:.1f} %"
    print(f"  CPU: whole process {proc_pct:.1f} % of one core, simulation thread {sim_txt}; "
          f"sim tick overruns {radio.overruns}")
    return res


def bench_kernel(n, steps=2000):
    """One simulation tick's physics (commander + 2 substeps + estimate + battery), per kernel."""
    import numpy as np

    from crazyflock.radio import physics
    out = {}
    for kernel in ("numpy", "numba"):
        if kernel == "numba" and physics.integrate_numba is None:
            continue
        f = physics.Fleet(np.random.default_rng(0), kernel=kernel)
        for i in range(n):
            f.add((0.5 * i, 0.0, 0.0), 0.0, 4.1, 0.002, 0.0)
        f.armed[:] = True
        t = 0.0
        f.step(t, 0.01)                      # compile / warm caches outside the timing
        t0 = time.perf_counter()
        for _ in range(steps):
            t += 0.01
            for i in range(n):
                f.set_lowlevel(i, t, v=(0.1, 0.0, 0.2))
            f.step(t, 0.01)
        out[kernel] = (time.perf_counter() - t0) / steps
    line = "  ".join(f"{k} {v * 1e3:.3f} ms" for k, v in out.items())
    ratio = f"   numpy / numba {out['numpy'] / out['numba']:.1f} x" if len(out) == 2 else ""
    print(f"\n[physics] {n} drones, per 10 ms tick (incl. setting {n} setpoints): {line}{ratio}")


def free_base_port(n):
    import socket
    for base in range(29850, 40000, 17):
        socks = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP ports")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--repeat", type=int, default=3, help="link-opening repetitions (median)")
    ap.add_argument("--no-udp", action="store_true", help="skip the UDP SITL transport")
    args = ap.parse_args(argv)
    cflib.crtp.init_drivers()
    print(f"bench_radio: {args.n} drones, {os.cpu_count()} CPUs, python {sys.version.split()[0]}")

    bench_kernel(args.n)
    radio = MockRadio(seed=0)
    uris = [f"radio://0/80/2M/E7E7E7E7{i + 1:02X}" for i in range(args.n)]
    for i, u in enumerate(uris):
        radio.add_drone(u, position=(0.5 * i, 0.0, 0.0))
    radio.install()
    bench("in-process driver", radio, uris, args)
    radio.close()

    if not args.no_udp:
        radio = MockRadio(seed=0)
        for i in range(args.n):
            radio.add_drone(f"radio://0/80/2M/E7E7E7E7{i + 1:02X}", position=(0.5 * i, 0.0, 0.0))
        server = SitlServer(radio, base_port=free_base_port(args.n)).start()
        bench("UDP SITL", radio, server.addresses, args)
        server.close()
        radio.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
