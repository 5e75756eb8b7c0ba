"""`crazyflock sitl`: an unmodified cflib script in another process flies over udp://."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import textwrap
import time

import pytest

from crazyflock.radio.udp import free_base_port

CLIENT = textwrap.dedent("""
    # A plain cflib script: only its URI says it talks to a simulator.
    import json, sys, time
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    from cflib.crazyflie.syncLogger import SyncLogger

    URI = sys.argv[1]
    cflib.crtp.init_drivers()
    out = {}

    def position(scf):
        lc = LogConfig(name='pos', period_in_ms=10)
        for v in ('x', 'y', 'z', 'vx', 'vy', 'vz'):
            lc.add_variable('stateEstimate.' + v, 'float')
        stamps = []
        with SyncLogger(scf, lc) as logger:
            for ts, data, _ in logger:
                stamps.append(ts)
                if len(stamps) == 20:
                    return [data['stateEstimate.' + v] for v in 'xyz'], stamps

    with SyncCrazyflie(URI, cf=Crazyflie(rw_cache=sys.argv[2])) as scf:
        cf = scf.cf
        scf.wait_for_params()
        out['start'], stamps = position(scf)
        out['period_ms'] = sorted(b - a for a, b in zip(stamps, stamps[1:]))[9]
        cf.param.set_value('posCtlPid.xVelMax', '0.8')
        time.sleep(0.2)
        out['param'] = float(cf.param.get_value('posCtlPid.xVelMax'))
        cf.supervisor.send_arming_request(True)
        time.sleep(0.2)
        out['armed'] = cf.supervisor.is_armed
        hl = cf.high_level_commander
        hl.takeoff(0.5, 1.0)
        time.sleep(1.3)
        out['flying'] = cf.supervisor.is_flying
        hl.go_to(1.0, 0.5, 0.6, 0.0, 1.2)
        time.sleep(1.5)
        out['after_go_to'], _ = position(scf)
        hl.land(0.0, 1.0)
        time.sleep(1.4)
        out['after_land'], _ = position(scf)
        out['flying_after_land'] = cf.supervisor.is_flying
    print(json.dumps(out))
""")


def start_server(*args, sigint_ignored=False):
    """`crazyflock sitl ARGS`, once it says it is serving. sigint_ignored: start it with SIGINT
    ignored, as a shell's `&` job (or a CI step run in the background) inherits it."""
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
    proc = subprocess.Popen([sys.executable, "-m", "crazyflock.cli", "sitl", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=ignore)
    lines = []
    deadline = time.time() + 20
    while time.time() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("serving"):
            return proc, lines
    proc.kill()
    raise AssertionError("sitl did not start: " + "".join(lines) + proc.stderr.read())


def stop_server(proc):
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()                 # a failing test must not leave a server running
        proc.communicate()
        raise
    return proc.returncode, err


def test_unmodified_cflib_script_flies_over_udp(tmp_path):
    port = free_base_port(2)
    proc, lines = start_server("--n", "2", "--port", str(port), "--seed", "3")
    try:
        assert f"udp://127.0.0.1:{port + 1}" in "".join(lines)
        script = tmp_path / "client.py"
        script.write_text(CLIENT)
        res = subprocess.run([sys.executable, str(script), f"udp://127.0.0.1:{port + 1}", str(tmp_path)],
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr[-2000:]
        out = json.loads(res.stdout.strip().splitlines()[-1])
    finally:
        rc, err = stop_server(proc)
    assert out["start"] == pytest.approx([0.5, 0.0, 0.0], abs=0.02)     # drone 1 of the default row
    assert out["period_ms"] == 10
    assert out["param"] == pytest.approx(0.8)
    assert out["armed"] and out["flying"]
    assert out["after_go_to"] == pytest.approx([1.0, 0.5, 0.6], abs=0.07)
    assert out["after_land"][2] < 0.03 and not out["flying_after_land"]
    assert rc in (0, 130) and "Traceback" not in err


def test_flight_file_positions_probe_and_clean_stop(tmp_path):
    flight = tmp_path / "f.yaml"
    flight.write_text("drones:\n  - {uri: radio://0/80/2M/E7E7E7E7A1, start: [1.5, -2.0]}\n"
                      "  - {uri: radio://0/80/2M/E7E7E7E7A2, start: [0.0, 1.0, 0.0]}\n")
    port = free_base_port(2)
    proc, lines = start_server(str(flight), "--port", str(port))
    try:
        assert "E7E7E7E7A1" in lines[0] and "[1.5, -2.0, 0.0]" in lines[0]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(1.0)
        s.sendto(b"\xff", ("127.0.0.1", port))               # cflib's scan probe
        assert s.recvfrom(64)[0] == b"\xff"
        s.close()
        # a second server on the same ports is a clear error, not a traceback
        res = subprocess.run([sys.executable, "-m", "crazyflock.cli", "sitl", "--n", "1",
                              "--port", str(port)],
                             capture_output=True, text=True, timeout=30)
        assert res.returncode == 2 and "--port" in res.stderr and "Traceback" not in res.stderr
    finally:
        rc, err = stop_server(proc)
    assert rc in (0, 130) and "Traceback" not in err


def test_ctrl_c_stops_a_server_that_inherited_sigint_ignored():
    proc, _ = start_server("--n", "1", "--port", str(free_base_port(1)), sigint_ignored=True)
    rc, err = stop_server(proc)
    assert rc == 130 and "sitl stopped" in err and "Traceback" not in err


def test_ctrl_c_while_the_server_starts_closes_what_was_started(monkeypatch, capsys):
    """A Ctrl-C an instant after the ports are bound: the simulation stops, exit 130, no leftovers."""
    import threading

    from crazyflock.cli import main
    from crazyflock.radio.udp import SitlServer

    def interrupted(self, radio=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(SitlServer, "start", interrupted)
    before = set(threading.enumerate())
    assert main(["sitl", "--n", "2", "--port", str(free_base_port(2))]) == 130
    assert "sitl stopped" in capsys.readouterr().err
    left = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    assert not left, left


def test_busy_port_fails_before_the_simulation_is_built(monkeypatch, capsys):
    """Another server on the ports: one line naming --port and the ports, exit 2, and no mock
    radio built first (its numba warm-up is most of a start)."""
    from crazyflock.cli import main
    from crazyflock.radio import MockRadio

    built = []
    real_init = MockRadio.__init__
    monkeypatch.setattr(MockRadio, "__init__",
                        lambda self, *a, **k: built.append(a) or real_init(self, *a, **k))
    base = free_base_port(3)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", base + 2))
    try:                          # --duration: should the ports bind anyway, the test still ends
        assert main(["sitl", "--n", "3", "--port", str(base), "--duration", "0.5"]) == 2
    finally:
        taken.close()
    err = capsys.readouterr().err
    assert f"--port: cannot bind 127.0.0.1:{base}..{base + 2}" in err and "Traceback" not in err
    assert built == []


@pytest.mark.parametrize("content, field", [
    ("drones: 3\n", "drones"),
    ("drones:\n  - {uri: radio://0/80/2M/E7E7E7E7A1}\n", "drones[0].start"),
    ("drones:\n  - {start: [0, 0]}\n", "drones[0].uri"),
    ("drones: [\n", "YAML syntax error"),
])
def test_bad_flight_file_is_one_line_error(tmp_path, content, field):
    flight = tmp_path / "bad.yaml"
    flight.write_text(content)
    res = subprocess.run([sys.executable, "-m", "crazyflock.cli", "sitl", str(flight)],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2
    assert field in res.stderr and str(flight) in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_bad_fault_flag_is_one_line_error():
    res = subprocess.run([sys.executable, "-m", "crazyflock.cli", "sitl", "--uplink-loss", "2"],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "uplink_loss" in res.stderr and "Traceback" not in res.stderr


def test_latency_at_flag_is_the_latency_at_s_fault():
    """--latency-at S: the latency / jitter flags apply from S s after the link opened (every
    FaultConfig field has its flag)."""
    import argparse
    from dataclasses import fields

    from crazyflock.commands import sitl
    from crazyflock.radio import FaultConfig

    ap = argparse.ArgumentParser()
    sitl.add_arguments(ap)
    faults, targets = sitl._faults(ap.parse_args(["--latency-ms", "60", "--latency-at", "12",
                                                  "--fault-drones", "1"]), 3)
    assert (faults.latency_ms, faults.latency_at_s, targets) == (60.0, 12.0, {1})
    assert {field for _, field, _, _ in sitl.FAULT_FLAGS} == {f.name for f in fields(FaultConfig)}


FAULT_CLIENT = textwrap.dedent("""
    import json, sys, time
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    from cflib.crazyflie.syncLogger import SyncLogger
    cflib.crtp.init_drivers()
    names = ['pm.vbat', 'pm.state', 'lighthouse.bsReceive', 'kalman.varPX']
    with SyncCrazyflie(sys.argv[1], cf=Crazyflie(rw_cache=sys.argv[2])) as scf:
        time.sleep(float(sys.argv[3]))
        lc = LogConfig(name='f', period_in_ms=10)
        for n in names:
            lc.add_variable(n)
        with SyncLogger(scf, lc) as logger:
            for _, data, _ in logger:
                print(json.dumps(data))
                break
""")


def test_sitl_fault_flags_reach_the_drones(tmp_path):
    port = free_base_port(2)
    proc, _ = start_server("--n", "2", "--port", str(port), "--fault-drones", "1",
                           "--low-battery-at", "0.2", "--lighthouse-dropout-at", "0.2")
    try:
        script = tmp_path / "fault_client.py"
        script.write_text(FAULT_CLIENT)
        out = {}
        clients = {k: subprocess.Popen([sys.executable, str(script), f"udp://127.0.0.1:{port + k}",
                                        str(tmp_path / f"toc{k}"), "0.6"], stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True)
                   for k in (0, 1)}                  # side by side: each its own drone and port
        try:
            for k, client in clients.items():
                stdout, stderr = client.communicate(timeout=60)
                assert client.returncode == 0, stderr[-2000:]
                out[k] = json.loads(stdout.strip().splitlines()[-1])
        finally:
            for client in clients.values():
                if client.poll() is None:
                    client.kill()
                    client.wait()
    finally:
        rc, err = stop_server(proc)
    assert out[0]["pm.state"] == 0 and out[0]["lighthouse.bsReceive"] > 0   # drone 0: no faults
    assert out[1]["pm.state"] == 3 and out[1]["pm.vbat"] < 3.2
    assert out[1]["lighthouse.bsReceive"] == 0 and out[1]["kalman.varPX"] > 1e-3
    assert rc in (0, 130)


LOSS_CLIENT = textwrap.dedent("""
    import sys, time
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    cflib.crtp.init_drivers()
    with SyncCrazyflie(sys.argv[1], cf=Crazyflie(rw_cache=sys.argv[2])) as scf:
        scf.wait_for_params()                   # request / reply traffic is not lost over UDP
        lc = LogConfig(name='v', period_in_ms=10)
        lc.add_variable('pm.vbat', 'float')
        stamps = []
        lc.data_received_cb.add_callback(lambda ts, d, c: stamps.append(ts))
        scf.cf.log.add_config(lc)
        lc.start()
        deadline = time.time() + 5.0
        while not stamps and time.time() < deadline:
            time.sleep(0.01)
        time.sleep(2.0)
        lc.stop()
        # the firmware stamps one packet per 10 ms period: the stamps say how many were sent
        periods = (stamps[-1] - stamps[0]) // 10 + 1 if stamps else 0
        print(len(stamps), periods)
""")


def test_sitl_loss_drops_streamed_data_but_connects(tmp_path):
    port = free_base_port(1)
    proc, _ = start_server("--n", "1", "--port", str(port), "--downlink-loss", "0.3",
                           "--uplink-loss", "0.2")
    try:
        script = tmp_path / "loss_client.py"
        script.write_text(LOSS_CLIENT)
        res = subprocess.run([sys.executable, str(script), f"udp://127.0.0.1:{port}", str(tmp_path)],
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr[-2000:]
        received, periods = map(int, res.stdout.strip().splitlines()[-1].split())
    finally:
        rc, _ = stop_server(proc)
    assert periods >= 150, f"only {periods} log periods in 2 s"
    assert 0.55 < received / periods < 0.85          # ~70 % of the log packets arrive
    assert rc in (0, 130)


def _ask(sock, port, payload: bytes, want: bytes, tries: int = 20) -> bytes | None:
    """Send `payload` to 127.0.0.1:port until a datagram starting with `want` comes back."""
    sock.settimeout(0.05)
    for _ in range(tries):
        sock.sendto(payload, ("127.0.0.1", port))
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            try:
                data, _ = sock.recvfrom(64)
            except (socket.timeout, BlockingIOError):
                break
            if data.startswith(want):
                return data
    return None


def test_no_datagram_stops_the_server(caplog):
    """The 5-byte set-by-name datagram that raised ValueError in the param port (and killed the only
    server thread), then 150 random datagrams on every CRTP port of every drone: each drone still
    answers an echo and its platform version, nothing reached the thread's last line of defence,
    and the malformed packets were logged, rate-limited (red before: the first one ended serving)."""
    import logging
    import random

    from crazyflock.radio import MockRadio
    from crazyflock.radio.firmware import malformed
    from crazyflock.radio.udp import SitlServer

    radio = MockRadio(seed=0)
    for k in range(2):
        radio.add_drone(f"radio://0/80/2M/E7E7E7E7{k + 1:02X}", position=(0.5 * k, 0.0, 0.0))
    server = SitlServer(radio, base_port=free_base_port(2)).start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(7)
    before = malformed.counts.get("malformed", 0)
    try:
        with caplog.at_level(logging.WARNING, logger="crazyflock.radio"):
            for k in range(2):
                port = server.base_port + k
                sock.sendto(bytes([0x2F, 0x00, 0x61, 0x62, 0x63]), ("127.0.0.1", port))  # no NULs
                for _ in range(150):
                    for crtp_port in range(16):
                        header = (crtp_port << 4) | rng.randrange(16)
                        data = bytes(rng.randrange(256) for _ in range(rng.randrange(31)))
                        if crtp_port == 15 and header & 3 == 3 and data[:1] == b"\xfe":
                            continue      # the nRF's power commands: a real drone obeys those too
                        sock.sendto(bytes([header]) + data, ("127.0.0.1", port))
                    time.sleep(0.001)     # within the socket buffer (its drops are another matter)
            for k in range(2):
                port = server.base_port + k
                echo = _ask(sock, port, bytes([0xFC]) + b"still-there", bytes([0xFC]) + b"still-there")
                assert echo == bytes([0xFC]) + b"still-there", f"drone {k} does not answer an echo"
                version = _ask(sock, port, bytes([0xDD, 0x00]), bytes([0xDD, 0x00]))
                assert version is not None and version[1:3] == bytes([0, 12])
        assert server.failed is None and server._thread.is_alive()
        dropped = malformed.counts.get("malformed", 0) - before
        logged = [r for r in caplog.records if "malformed packet" in r.getMessage()]
        assert dropped > 20, dropped                       # the fuzz did reach the decoders
        assert 1 <= len(logged) < dropped                  # ... and the log was rate-limited
        assert not [r for r in caplog.records if "failed" in r.getMessage()]
    finally:
        sock.close()
        server.close()
        radio.close()


def test_a_dead_server_thread_ends_the_process(monkeypatch, capsys):
    """Should the serving thread die anyway, `sitl` says so and exits 1 instead of 'serving' on."""
    from crazyflock.cli import main
    from crazyflock.radio.udp import SitlServer

    def broken(self):
        raise RuntimeError("selector broke")

    monkeypatch.setattr(SitlServer, "_serve_loop", broken)
    assert main(["sitl", "--n", "1", "--port", str(free_base_port(1)), "--duration", "20"]) == 1
    err = capsys.readouterr().err
    assert "sitl: the server thread stopped, no drone is served: RuntimeError: selector broke" in err


CRASH_CLIENT = textwrap.dedent("""
    # Two drones the layout put 2 cm apart take off together: they touch.
    import sys, time
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    cflib.crtp.init_drivers()
    scfs = [SyncCrazyflie(u, cf=Crazyflie(rw_cache=sys.argv[1])) for u in sys.argv[2:]]
    for scf in scfs:
        scf.open_link()
        scf.cf.supervisor.send_arming_request(True)
    time.sleep(0.3)
    for scf in scfs:
        scf.cf.high_level_commander.takeoff(0.5, 1.0)
    time.sleep(2.0)
    for scf in scfs:
        scf.close_link()
""")


def test_layout_file_and_crashes_told_to_the_operator(tmp_path):
    """--layout places the drones; a crash is printed as it happens, and the summary at the end
    names the crashed drones (red before: the SITL printed nothing and had no --layout)."""
    layout = tmp_path / "layout.yaml"
    layout.write_text("- [0, 0]\n- [0.02, 0]\n- {start: [1.0, 1.0, 0.0], yaw_deg: 90}\n")
    base = free_base_port(3)
    proc, lines = start_server("--layout", str(layout), "--port", str(base))
    assert "start [0.02, 0.0, 0.0]" in lines[1] and "start [1.0, 1.0, 0.0]" in lines[2]
    client = tmp_path / "client.py"
    client.write_text(CRASH_CLIENT)
    res = subprocess.run([sys.executable, str(client), str(tmp_path / "cache"),
                          f"udp://127.0.0.1:{base}", f"udp://127.0.0.1:{base + 1}"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=10)
    assert "drone 0 (radio://0/80/2M/E7E7E7E701): SUP: Crashed, recovery required" in out
    assert "drone 1 (radio://0/80/2M/E7E7E7E702): SUP: Crashed, recovery required" in out
    assert "sitl summary: 3 drones, crashed: [0, 1], locked: none" in out


@pytest.mark.parametrize("content, field", [
    ("- [0]\n", "[0]: must be [x, y] or [x, y, z]"),
    ("- [0, 0]\n- {start: [1, 0], yaw_deg: north}\n", "[1].yaw_deg"),
    ("[]\n", "must be a list of 1 to 100 start positions"),
    ("- [0, true]\n", "[0]: must be"),
    ("- {start: [0, 0], start: [1, 0]}\n", "duplicate key 'start'"),   # the one safe YAML reader
])
def test_bad_layout_is_one_line_error(tmp_path, content, field):
    layout = tmp_path / "bad.yaml"
    layout.write_text(content)
    res = subprocess.run([sys.executable, "-m", "crazyflock.cli", "sitl", "--layout", str(layout)],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and field in res.stderr and "Traceback" not in res.stderr, res.stderr


def test_socket_buffer_drops_are_counted_and_logged(monkeypatch, caplog):
    """A burst larger than the receive buffer while the server is busy: the kernel drops the
    excess; the server counts it and says so (red before: silent)."""
    import logging
    import threading

    from crazyflock.radio import MockRadio
    from crazyflock.radio.udp import SitlServer

    import os
    if not os.path.exists("/proc/net/udp"):
        pytest.skip("no /proc/net/udp: the kernel's drop count is Linux's")
    busy = threading.Event()
    real = SitlServer._link_for

    def slow(self, i, addr):           # the first datagram keeps the thread busy for a while
        if not busy.is_set():
            busy.set()
            time.sleep(1.0)
        return real(self, i, addr)

    monkeypatch.setattr(SitlServer, "_link_for", slow)
    radio = MockRadio(seed=0)
    radio.add_drone("radio://0/80/2M/E7E7E7E701")
    server = SitlServer(radio, base_port=free_base_port(1)).start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with caplog.at_level(logging.WARNING, logger="crazyflock.radio"):
            addr = ("127.0.0.1", server.base_port)
            sock.sendto(bytes([0xF0 | 0x0C]) + b"x", addr)
            assert busy.wait(5.0)
            for k in range(20000):
                sock.sendto(bytes([0xF2 | 0x0C]) + k.to_bytes(4, "little") * 7, addr)   # link sink
            def logged():                  # the server's thread logs just after it counts
                return any("datagrams dropped by a full socket receive buffer" in r.getMessage()
                           for r in caplog.records)
            end = time.monotonic() + 5.0
            while not (server.dropped.get(0) and logged()) and time.monotonic() < end:
                time.sleep(0.05)
            assert server.dropped.get(0, 0) > 0
            assert logged()
            assert _ask(sock, server.base_port, bytes([0xFC]) + b"after", bytes([0xFC]) + b"after")
    finally:
        sock.close()
        server.close()
        radio.close()


CONNECT_CLIENT = textwrap.dedent("""
    import sys, time
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    cflib.crtp.init_drivers()
    t0 = time.monotonic()
    try:
        with SyncCrazyflie(sys.argv[1], cf=Crazyflie(rw_cache=None)):
            print("connected")
    except Exception as exc:
        print("failed", type(exc).__name__)
""")


def test_a_powered_off_drone_fails_a_udp_connect_instead_of_hanging(tmp_path):
    """After the nRF's ALLOFF the drone's port closes: cflib's UdpDriver gets 'port unreachable'
    and the connect fails (red before: it waited for ever); a reboot opens the port again."""
    from crazyflock.radio import MockRadio
    from crazyflock.radio.udp import SitlServer

    uri = "radio://0/80/2M/E7E7E7E701"
    radio = MockRadio(seed=0)
    radio.add_drone(uri)
    server = SitlServer(radio, base_port=free_base_port(1)).start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ack = _ask(sock, server.base_port, bytes([0xFF, 0xFE, 0x01]), bytes([0xFF, 0xFE, 0x01]))
        assert ack is not None                                   # the nRF acks the power-off
        client = tmp_path / "connect.py"
        client.write_text(CONNECT_CLIENT)
        res = subprocess.run([sys.executable, str(client), server.addresses[0]],
                             capture_output=True, text=True, timeout=60)
        assert res.stdout.startswith("failed"), res.stdout + res.stderr
        radio.reboot(uri)
        time.sleep(0.5)
        assert _ask(sock, server.base_port, bytes([0xFC]) + b"back", bytes([0xFC]) + b"back")
    finally:
        sock.close()
        server.close()
        radio.close()
