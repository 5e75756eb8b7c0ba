"""The mock's ground truth after a flight: the one home of what every flight test asserts of it
(tests/test_fault_campaign.py's scenarios, tests/test_fly.py's flights): every drone on the floor,
motors off, none crashed unless the summary lists it, no two drones touched (a propeller contact
tumbles both: the mock's `tumbled`, kept until a reboot), `landed` no more than the drones truly down."""

from __future__ import annotations

# what the mock knows that the station doesn't: its home is the package (tools read it too)
from crazyflock.radio.groundtruth import down, settle_on_the_ground, touched  # noqa: F401


LANDING_CUT_Z, LANDING_CUT_VZ = 0.15, 0.6   # m, m/s: true height and speed as the motors stop


def judge(s: dict, truth, labels, h, why, fell_ok: bool = False) -> None:
    """Ground truth against the summary: every drone on the floor, motors off; no contact between
    drones; none crashed (unless `fell_ok`, then each crashed drone is listed as stopped in the
    air, fallen or dropped); `landed` never counts more than the drones truly down and intact.
    `h`: the campaign's Harness (its contacts seen each tick, the motors' last stops), or None."""
    intact = 0
    for lab, st in zip(labels, truth):
        assert not st["motors_on"] and st["pos"][2] < 0.05, (why, lab, st)
        if st["crashed"]:
            assert fell_ok, (why, lab, st)
            assert (lab in s["motors_stopped_in_air"] or lab in s["fallen"]
                    or lab in s["dropped_drones"]), (why, lab, st)
        else:
            intact += 1
    assert not touched(truth) and not (h is not None and h.contact), why
    assert s["landed"] <= intact, why
    # on ground truth, the motors of a drone the summary does not list as stopped otherwise (in
    # the air on purpose, by time, fallen, dropped) stop at the end of its landing, not above it.
    # Not "at rest": the planner's high-level land stops the motors itself at the end of its
    # polynomial, which the PID trails (0.066-0.10 m up at -0.35..-0.43 m/s in this campaign, a
    # drop to the floor the station cannot prevent); the station's own stop waits for rest
    # (test_mission, test_flight_trajectory)
    listed = {*s.get("motors_stopped_in_air", []), *s.get("fallen", []),
              *s.get("dropped_drones", []), *s.get("stopped_by_time", [])}
    for i, (z, vz) in (h.cut.items() if h is not None else ()):
        if labels[i] not in listed and s["exit_code"] != 4:
            assert z < LANDING_CUT_Z and abs(vz) < LANDING_CUT_VZ, (why, labels[i], "cut at", z, vz)


