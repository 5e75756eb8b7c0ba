"""tools/label_saturation.py: the saturated share on a hand-built state, gain parsing, and the
tool end to end on a short run of the shipped STGNN L=3."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crazyflock.control.expert import ExpertGains
from crazyflock.world import training_scenario

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("label_saturation",
                                                  ROOT / "tools" / "label_saturation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


tool = _tool()


def test_saturated_share_hand_computed():
    # two robots at rest 5.4 m apart, 40 m from every obstacle: no potential, no beta term,
    # no consensus; the label is the leader pull -cg c1 (p - p_r). Robot 0 is (-2, -5) m off the
    # leader: 24 * (2, 5) = (48, 120) at the stiff gains, both beyond the clip; robot 1 is
    # (0.1, 0) off: (2.4, 0). So 2 of 4 components are saturated.
    sc = training_scenario(2)
    p_r = np.array([[0.0, -40.0]])
    p = np.array([[[-2.0, -45.0], [0.1, -40.0]]])
    states = dict(p=p[None], v=np.zeros((1, 1, 2, 2)), p_r=p_r[None], v_r=np.zeros((1, 1, 2)),
                  alive=np.ones((1, 1), bool), scenario=sc)
    assert tool.saturated_share(states, ExpertGains()) == pytest.approx(2 / 4)
    soft = ExpertGains(ca=0.5, cb=0.25, cg=2.0, c1=3.0)   # 12 and 30: still beyond the clip
    assert tool.saturated_share(states, soft) == pytest.approx(2 / 4)
    gentle = ExpertGains(ca=0.1, cb=0.1, cg=0.5, c1=3.0)  # 3 and 7.5: none
    assert tool.saturated_share(states, gentle) == 0.0
    states["alive"][:] = False
    assert tool.saturated_share(states, ExpertGains()) == 0.0


def test_parse_gains():
    assert tool.parse_gains("stiff") == ExpertGains()
    assert tool.parse_gains("ca=1,cb=0.5,cg=4,c1=3") == ExpertGains(1.0, 0.5, 4.0, 3.0)
    with pytest.raises(SystemExit, match="--gains 'ca=x'"):
        tool.parse_gains("ca=x")


@pytest.mark.slow
def test_tool_prints_both_tables_for_the_named_sets(tmp_path, capsys):
    """The two runs in this process (the tool's main), the bad --policy in a real one (its exit
    code and stderr)."""
    argv = ["--policy-sizes", "20", "--own-sizes", "20", "--sat-trials", "2", "--every", "20",
            "--sizes", "20", "--trials", "2", "--cache", str(tmp_path)]

    def run():
        tool.main(argv)
        return capsys.readouterr().out

    stdout = run()
    rows = {line.split(" |")[0].strip("| "): line for line in stdout.splitlines()
            if line.startswith("| stiff") or line.startswith("| soft")}
    assert set(rows) == {"stiff (ca=2,cb=2,cg=8,c1=3)", "soft (ca=0.5,cb=0.25,cg=2,c1=3)"}
    share = {k: [float(x.strip(" %")) for x in v.split("|")[2:-1]] for k, v in rows.items()}
    stiff, soft = share["stiff (ca=2,cb=2,cg=8,c1=3)"], share["soft (ca=0.5,cb=0.25,cg=2,c1=3)"]
    assert soft[1] < stiff[1]           # fewer saturated labels on the policy's states
    assert "expert soft (ca=0.5,cb=0.25,cg=2,c1=3): 2 trials" in stdout
    assert (tmp_path / "states_n20.npz").is_file()   # the recording is cached (no pickle)
    # the saturation tables again, from the cache ("\nexpert ": the closed-loop tables' titles;
    # the first "expert " is in the saturation title line, which was all that had been compared)
    tables = stdout.split("\nexpert ")[0]
    assert "| soft (ca=0.5" in tables and run().split("\nexpert ")[0] == tables
    bad = subprocess.run([sys.executable, str(ROOT / "tools" / "label_saturation.py"), "--policy",
                          str(tmp_path / "none.onnx")], capture_output=True, text=True)
    assert bad.returncode == 1 and "no such file" in bad.stderr and "Traceback" not in bad.stderr


def test_collision_kinds_labels_with_the_controllers_gains_or_the_named_set():
    tool_path = str(ROOT / "tools" / "collision_kinds.py")
    run = lambda *a: subprocess.run([sys.executable, tool_path, "--controller", "expert",  # noqa: E731
                                     "--n", "6", "--trials", "2", *a], capture_output=True,
                                    text=True, timeout=300)
    own, soft = run(), run("--expert-gains", "soft")
    assert own.returncode == 0 and soft.returncode == 0, own.stderr + soft.stderr
    assert "0 collided; expert label (stiff) saturated" in own.stdout
    assert "0 collided; expert label (soft) saturated" in soft.stdout
    bad = run("--expert-gains", "wobbly")
    assert bad.returncode == 2 and "invalid choice: 'wobbly'" in bad.stderr
