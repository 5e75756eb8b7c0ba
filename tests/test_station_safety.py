"""The per-tick safety checks (pure numpy): what each finding is and which action it asks for."""

from __future__ import annotations

import numpy as np

from crazyflock.station import safety as sf
from crazyflock.station.config import Safety
from crazyflock.station.link import Snapshot, radio_budget

LABELS = ["a", "b", "c"]
LO, HI = (-1.0, -1.0, 0.0), (1.0, 1.0, 1.5)


def snap(pos=None, **kw):
    pos = np.array([[0.0, 0.0, 0.5], [0.5, 0.0, 0.5], [-0.5, 0.0, 0.5]]) if pos is None else pos
    base = dict(pos=pos, vel=np.zeros((3, 3)), age=np.full(3, 0.01), vbat=np.full(3, 4.0),
                var=np.full(3, 1e-5), bs_active=np.full(3, 2), lq=np.full(3, 100.0),
                lost=np.zeros(3, bool))
    base.update(kw)
    return Snapshot(**base)


def check(s, active=None, since=None, now=0.0, airborne=True, **safety):
    return sf.check_tick(s, np.ones(3, bool) if active is None else active, LABELS, LO, HI,
                         Safety(**safety), np.full(3, np.inf) if since is None else since, now,
                         airborne)


def test_all_good():
    assert check(snap()) == []


def test_geofence_breach_lands_all():
    s = snap()
    s.pos[1, 0] = 1.2
    (f,) = check(s)
    assert f.action == sf.LAND_ALL and f.drones == [1] and "geofence breach" in f.reason
    s = snap()
    s.pos[2, 2] = 1.6                      # above the ceiling
    assert check(s)[0].action == sf.LAND_ALL


def test_separation_below_limit_lands_all():
    s = snap()
    s.pos[1, :2] = [0.1, 0.0]
    (f,) = check(s, min_separation_m=0.15)
    assert f.action == sf.LAND_ALL and sorted(f.drones) == [0, 1] and "separation 0.1000" in f.reason


def test_stale_lost_and_untrusted_drones_are_dropped():
    s = snap(age=np.array([0.01, 0.5, 0.01]))
    (f,) = check(s, link_timeout_s=0.3)
    assert f.action == sf.DROP and f.drones == [1] and "no state for 500 ms" in f.reason
    s = snap(lost=np.array([False, False, True]))
    assert [(f.action, f.drones) for f in check(s)] == [(sf.DROP, [2])]
    s = snap(var=np.array([1e-5, 1e-5, 0.5]))
    assert [(f.action, f.drones) for f in check(s)] == [(sf.DROP, [2])]
    # already dropped drones are not reported again and do not count for separation
    s = snap(lost=np.array([False, False, True]))
    s.pos[2, :2] = [0.05, 0.0]
    assert check(s, active=np.array([True, True, False])) == []


def test_low_battery_must_last_one_second():
    s = snap(vbat=np.array([4.0, 3.2, 4.0]))
    since = np.full(3, np.inf)
    assert check(s, since=since, now=10.0) == []
    assert check(s, since=since, now=10.5) == []
    (f,) = check(s, since=since, now=11.1)
    assert f.action == sf.LAND_ALL and f.drones == [1] and "battery 3.20 V" in f.reason


def test_on_the_ground_only_link_checks():
    s = snap()
    s.pos[1, 0] = 5.0
    assert check(s, airborne=False) == []


def test_clamp_norm():
    x = sf.clamp_norm(np.array([[3.0, 4.0], [0.3, 0.4]]), 1.0)
    assert np.allclose(x, [[0.6, 0.8], [0.3, 0.4]])


def test_radio_budget_per_dongle():
    uris = [f"radio://0/80/2M/E7E7E7E70{i}" for i in range(1, 7)] + ["radio://1/40/2M/E7E7E7E707",
                                                                      "udp://127.0.0.1:19850"]
    b = radio_budget(uris, 100.0)
    assert [(r["radio"], r["drones"], r["packets_per_s"]) for r in b] == [(0, 6, 660.0), (1, 1, 110.0)]


def test_operator_findings():
    assert sf.operator_findings(None, False) == []
    (f,) = sf.operator_findings("SIGINT", False)
    assert f.action == sf.INTERRUPT and f.reason == "SIGINT"
    (f,) = sf.operator_findings("SIGTERM", True)
    assert f.action == sf.ESTOP and f.reason == "second SIGTERM"
