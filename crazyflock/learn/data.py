"""Imitation data: closed-loop rollouts labelled by the centralized expert, stored as plain npz.

A `Dataset` holds whole episodes -- observations X (E,T,N,18), the loss-free who-hears-whom
adjacency (E,T,N,N), the expert's label u* (E,T,N,2) for every visited state and an alive mask
(E,T) -- so a sample at tick t can be re-windowed to any history depth L (ticks t-L..t).
`collect` rolls out the expert (beta = 1) or the learner mixed with the expert by
u = beta u* + (1 - beta) u_learner (DAgger's mixture policy); the expert labels every visited
state either way. Files are npz without pickle; the scenario is recorded as JSON inside.

A Dataset is dense in N, so it holds one swarm size; `Mix` holds one Dataset per size for
training on several (`crazyflock train --n 20 50 100`), and fitting draws batches of one size.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crazyflock.control.expert import ExpertGains, gains_to_record
from crazyflock.errors import UserError
from crazyflock.observe import neighbours, observe
from crazyflock.rollout import rollout

FORMAT = "crazyflock-dataset/1"
MIX_FORMAT = "crazyflock-dataset-mix/1"   # several sizes in one file (one size: FORMAT)
ARRAYS = ("X", "adj", "U", "alive", "source", "beta")


def scenario_record(scenario) -> dict:
    """The scenario as plain JSON data (recorded in datasets and model metadata)."""
    lead = scenario.leader
    return dict(name=scenario.name, n=scenario.n, steps=scenario.steps, dt=scenario.dt,
                rc=scenario.rc, umax=scenario.umax, vmax=scenario.vmax,
                min_dist=scenario.min_dist,
                obstacles=np.asarray(scenario.obstacles, float).reshape(-1, 3).tolist(),
                leader=dict(start=list(lead.start), direction=list(lead.direction),
                            speed=lead.speed, waypoints=[list(w) for w in lead.waypoints]))


@dataclass
class Dataset:
    X: np.ndarray          # (E, T, N, 18) float32
    adj: np.ndarray        # (E, T, N, N) bool
    U: np.ndarray          # (E, T, N, 2) float32, expert labels
    alive: np.ndarray      # (E, T) bool: the state at tick t was visited (no collision before)
    source: np.ndarray     # (E,) int: DAgger iteration that produced the episode (0 = expert)
    beta: np.ndarray       # (E,) float: expert weight of the policy that flew it
    scenario: dict = field(default_factory=dict)
    expert: dict = field(default_factory=dict)    # expert gains that made the labels

    @property
    def episodes(self) -> int:
        return int(self.X.shape[0])

    @property
    def states(self) -> int:
        return int(self.alive.sum())

    def __add__(self, other: "Dataset") -> "Dataset":
        if self.X.shape[1:] != other.X.shape[1:]:
            raise ValueError(f"cannot aggregate datasets of shapes {self.X.shape} and "
                             f"{other.X.shape}")
        cat = lambda a, b: np.concatenate([a, b])  # noqa: E731
        return Dataset(cat(self.X, other.X), cat(self.adj, other.adj), cat(self.U, other.U),
                       cat(self.alive, other.alive), cat(self.source, other.source),
                       cat(self.beta, other.beta), self.scenario or other.scenario,
                       self.expert or other.expert)

    def subset(self, episodes) -> "Dataset":
        e = np.asarray(episodes)
        return Dataset(self.X[e], self.adj[e], self.U[e], self.alive[e], self.source[e],
                       self.beta[e], self.scenario, self.expert)

    # ---- windows for a history depth L --------------------------------------------------
    def indices(self, stride: int, rng: np.random.Generator | None = None):
        """(episode, tick) of every `stride`-th visited state; with rng a random phase per
        episode (so successive epochs see different, decorrelated ticks)."""
        e_all, t_all = [], []
        T = self.X.shape[1]
        for e in range(self.episodes):
            phase = int(rng.integers(stride)) if rng is not None else 0
            t = np.arange(phase, T, stride)
            t = t[self.alive[e, t]]
            e_all.append(np.full(len(t), e))
            t_all.append(t)
        return np.concatenate(e_all), np.concatenate(t_all)

    def windows(self, e, t, L: int):
        """Windows for samples (e, t): X (S,L+1,N,18), adj (S,L+1,N,N), reset (S,L+1), U (S,N,2).
        Ticks before an episode's start are clamped to tick 0 and flagged `reset`."""
        idx = t[:, None] - L + np.arange(L + 1)[None, :]
        reset = idx <= 0
        idx = np.maximum(idx, 0)
        ee = e[:, None]
        return self.X[ee, idx], self.adj[ee, idx], reset, self.U[e, t]

    # ---- files ----------------------------------------------------------------------------
    def save(self, path) -> Path:
        return _save_npz(path, dict(format=FORMAT, scenario=self.scenario, expert=self.expert),
                         {k: getattr(self, k) for k in ARRAYS})

    @classmethod
    def load(cls, path) -> "Dataset":
        mix = Mix.load(path)
        if len(mix.parts) != 1:
            raise UserError(f"{path}:format: expected {FORMAT!r} (one swarm size), got "
                            f"{MIX_FORMAT!r} with sizes {mix.sizes}")
        return mix.parts[0]

    @classmethod
    def _from_npz(cls, z, meta: dict, suffix: str = "") -> "Dataset":
        return cls(*(z[k + suffix] for k in ARRAYS), meta.get("scenario", {}),
                   meta.get("expert", {}))

    @property
    def n(self) -> int:
        """Robots per swarm."""
        return int(self.X.shape[2])


@dataclass
class Mix:
    """Episodes at several swarm sizes: one `Dataset` per N, ascending N (a Dataset is dense in
    N). Fitting splits, draws and batches each part on its own (`crazyflock.learn.train`), so a
    batch's windows share N; normalization pools every part. One part behaves, saves and
    loads exactly as that Dataset."""
    parts: list[Dataset]

    @classmethod
    def of(cls, data) -> "Mix":
        """A Mix as is; a Dataset as the Mix of its one size."""
        return data if isinstance(data, Mix) else cls([data])

    @property
    def sizes(self) -> list[int]:
        return [p.n for p in self.parts]

    @property
    def episodes(self) -> int:
        return sum(p.episodes for p in self.parts)

    @property
    def states(self) -> int:
        return sum(p.states for p in self.parts)

    @property
    def source(self) -> np.ndarray:
        return np.concatenate([p.source for p in self.parts])

    def __add__(self, other) -> "Mix":
        """Aggregate: each of `other`'s sizes joins this Mix's part of that N (a new N a part
        of its own)."""
        parts = {p.n: p for p in self.parts}
        for p in Mix.of(other).parts:
            parts[p.n] = parts[p.n] + p if p.n in parts else p
        return Mix([parts[n] for n in sorted(parts)])

    def save(self, path) -> Path:
        """One size: the plain Dataset file (FORMAT); several: MIX_FORMAT, part i's arrays
        suffixed with i."""
        if len(self.parts) == 1:
            return self.parts[0].save(path)
        meta = dict(format=MIX_FORMAT, sizes=self.sizes,
                    parts=[dict(scenario=p.scenario, expert=p.expert) for p in self.parts])
        return _save_npz(path, meta, {f"{k}{i}": getattr(p, k) for i, p in enumerate(self.parts)
                                      for k in ARRAYS})

    @classmethod
    def load(cls, path) -> "Mix":
        """A file of either format (npz without pickle), or a UserError naming it."""
        path = Path(path)
        if not path.is_file():
            raise UserError(f"{path}: dataset file missing")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if meta.get("format") == FORMAT:
                    return cls([Dataset._from_npz(z, meta)])
                if meta.get("format") != MIX_FORMAT:
                    raise UserError(f"{path}:format: expected {FORMAT!r} or {MIX_FORMAT!r}")
                return cls([Dataset._from_npz(z, m, str(i)) for i, m in enumerate(meta["parts"])])
        except (ValueError, KeyError, TypeError, OSError) as exc:
            raise UserError(f"{path}: not a crazyflock dataset ({exc})") from None


def _save_npz(path, meta: dict, arrays: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays, meta=np.array(json.dumps(meta)))
    return path


def collect(scenario, batch: int, seed: int, policy=None, beta: float = 1.0,
            kick: float = 0.0, kick_every: int = 100, progress: bool = False,
            gains: ExpertGains = ExpertGains()) -> Dataset:
    """Fly `batch` episodes of `scenario` from seeded initial states and label every visited
    state with the expert (`crazyflock.rollout.rollout`, the loop evaluation flies too).
    policy=None (or beta=1): the expert flies; otherwise the mixture u = beta u* + (1 - beta)
    policy(...). Collided episodes stop being recorded (alive mask; nothing is recorded after
    the last episode has collided).

    kick > 0: every `kick_every` ticks each robot's velocity gets a seeded random kick
    ~ N(0, kick^2) per axis (a gust). The expert's recoveries from such disturbances are the
    states a learner drifts into and the expert data otherwise lacks (as DART, Laskey et al.
    2017); labels stay the clean expert action."""
    rc, T, N = scenario.rc, scenario.steps, scenario.n
    X = np.zeros((batch, T, N, 18), np.float32)
    adj = np.zeros((batch, T, N, N), bool)
    U = np.zeros((batch, T, N, 2), np.float32)
    alive = np.zeros((batch, T), bool)

    def record(t, world, p_r, v_r, u, u_e, live):
        X[:, t] = observe(world.p, world.v, p_r, v_r, world.obstacles, rc)
        adj[:, t] = neighbours(world.p, rc)
        U[:, t] = u_e
        alive[:, t] = world.alive

    rollout(scenario, batch, seed, policy, beta=beta if policy is not None else 1.0, gains=gains,
            kick=kick, kick_every=kick_every, on_tick=record, progress=progress, desc="collect")
    return Dataset(X, adj, U, alive, np.zeros(batch, np.int64), np.full(batch, float(beta)),
                   scenario_record(scenario), gains_to_record(gains))
