"""Expert data, then DAgger (Ross et al. 2011): the whole training recipe of one model.

1. Fly the expert on the training scenario (seeded initial swarms, velocity kicks every second
   so that recoveries are in the data), label, fit.
2. For k = 1..K: fly the mixture u = beta_k u* + (1 - beta_k) u_learner with
   beta_k = beta0 * decay^(k-1) through the learner's real information path (DroneStep over the
   emulated radio), label every visited state with the expert, aggregate, refit (warm start).
Closed-loop success needs step 2: the learner visits states the expert never does.

Reproducible: every random draw (initial swarms, kicks, model init, epoch order) comes from
`DaggerConfig.seed`, and budgets are epochs, so the same config gives the same weights.
"""

from __future__ import annotations

import subprocess
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from crazyflock.control.expert import DEFAULT_GAIN_SET, ExpertGains, gain_set
from crazyflock.learn.controller import TorchController
from crazyflock.learn.data import Dataset, collect, expert_record, scenario_record
from crazyflock.learn.models import build
from crazyflock.learn.train import FitConfig, fit, resolve_device, set_normalization


@dataclass(frozen=True)
class DaggerConfig:
    expert_episodes: int = 36
    kick: float = 0.5              # m/s velocity kicks every second in the expert episodes
    iterations: int = 5
    episodes_per_iter: int = 6
    beta0: float = 0.3
    beta_decay: float = 1.0 / 3.0
    fit0: FitConfig = field(default_factory=FitConfig)
    fit_k: FitConfig = field(default_factory=lambda: FitConfig(epochs=10, patience=4,
                                                                lr=5e-4))
    seed: int = 0
    expert_gains: str = DEFAULT_GAIN_SET   # crazyflock.control.expert.GAIN_SETS name

    def beta(self, k: int) -> float:
        return self.beta0 * self.beta_decay ** (k - 1)


def expert_dataset(scenario, episodes: int, seed: int, cache: Path | None = None,
                   log=print, kick: float = 0.0, gains: ExpertGains = ExpertGains()) -> Dataset:
    """Expert rollouts (cached as npz when `cache` is given and matches)."""
    want = dict(expert_record(gains), kick=float(kick))
    if cache is not None and Path(cache).is_file():
        data = Dataset.load(cache)
        if (data.episodes == episodes and data.scenario == scenario_record(scenario)
                and data.expert == want):
            log(f"expert data: {cache} ({data.episodes} episodes, {data.states} states)")
            return data
    t0 = time.perf_counter()
    data = collect(scenario, episodes, seed=10_000 + seed, kick=kick, gains=gains)
    data.expert = want
    log(f"expert data: {episodes} episodes, {data.states} states, "
        f"{time.perf_counter() - t0:.1f}s")
    if cache is not None:
        data.save(cache)
    return data


def git_state(folder: Path | None = None) -> dict:
    """{"commit": HEAD or None, "dirty": uncommitted changes under `folder` (default the
    crazyflock package) or None when unknown}: the code a model was trained with. Outside a git
    checkout (an installed wheel, no git binary) both are None, never an error."""
    folder = Path(folder) if folder is not None else Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=folder, timeout=10)
        if head.returncode != 0 or not head.stdout.strip():
            return dict(commit=None, dirty=None)
        status = subprocess.run(["git", "status", "--porcelain", "--", "."], capture_output=True,
                                text=True, cwd=folder, timeout=10)
        dirty = bool(status.stdout.strip()) if status.returncode == 0 else None
        return dict(commit=head.stdout.strip(), dirty=dirty)
    except (OSError, subprocess.SubprocessError):
        return dict(commit=None, dirty=None)


def git_commit(folder: Path | None = None) -> str | None:
    """HEAD, with "+dirty" when crazyflock/ has uncommitted changes (None outside git)."""
    g = git_state(folder)
    return None if g["commit"] is None else g["commit"] + ("+dirty" if g["dirty"] else "")


def train_policy(kind: str, L: int, scenario, cfg: DaggerConfig = DaggerConfig(),
                 data: Dataset | None = None, log=print, progress: bool | None = None,
                 aggr: str = "mean", hidden: int = 128, device: str = "cpu"):
    """Train one model end to end on `device` ("cpu" | "cuda" | "auto"; DAgger's rollouts run
    the model through ONNX Runtime on CPU, through torch on cuda).
    Returns (model on CPU, metadata dict for checkpoint.save)."""
    t0 = time.perf_counter()
    dev = resolve_device(device)
    torch.manual_seed(cfg.seed)
    gains = gain_set(cfg.expert_gains)
    if data is not None and data.expert and any(data.expert.get(k) != g
                                                for k, g in expert_record(gains).items()):
        raise ValueError(f"data labelled by expert {data.expert}, training with "
                         f"{cfg.expert_gains!r} = {expert_record(gains)}")
    if data is None:
        data = expert_dataset(scenario, cfg.expert_episodes, cfg.seed, log=log, kick=cfg.kick,
                              gains=gains)
    model = build(kind, L, aggr=aggr, hidden=hidden)
    set_normalization(model, data)
    model.to(dev)
    name = f"{kind}_l{L}"
    fits = [fit(model, data, replace(cfg.fit0, seed=cfg.seed), desc=f"{name} expert",
                progress=progress, log=log)]
    log(f"{name} expert fit: {fits[-1]['epochs']} epochs, val {fits[-1]['best_val']:.5f}, "
        f"{fits[-1]['seconds']:.0f}s ({fits[-1]['stop']})")
    dagger = []
    for k in range(1, cfg.iterations + 1):
        beta = cfg.beta(k)
        tk = time.perf_counter()
        ctrl = TorchController.from_model(model, name=name)   # ORT on CPU, torch on cuda
        new = collect(scenario, cfg.episodes_per_iter, seed=20_000 + 100 * cfg.seed + k,
                      policy=ctrl, beta=beta, gains=gains)
        new.source[:] = k
        survived = float(new.alive[:, -1].mean())
        rollout_s = time.perf_counter() - tk
        data = data + new
        rec = fit(model, data, replace(cfg.fit_k, seed=cfg.seed + k), desc=f"{name} dagger {k}",
                  progress=progress, log=log)
        fits.append(rec)
        dagger.append(dict(iteration=k, beta=beta, episodes=cfg.episodes_per_iter,
                           survived=survived, rollout_seconds=rollout_s,
                           rollout_backend=ctrl.backend_name,
                           val=rec["best_val"], epochs=rec["epochs"]))
        log(f"{name} dagger {k}: beta {beta:.3f}, mixture flew {survived:.0%} of episodes "
            f"without collision, {data.episodes} episodes, val {rec['best_val']:.5f}, "
            f"{rec['epochs']} epochs")
    seconds = time.perf_counter() - t0
    model.cpu()
    capped = sum(f["stop"] == "time cap" for f in fits)
    if capped:
        log(f"{name}: WARNING: {capped} of {len(fits)} fits were cut short by the wall-clock "
            f"safety cap: the weights depend on the machine's speed")
    meta = dict(dt=scenario.dt, rc=scenario.rc, training_scenario=scenario_record(scenario),
                expert=expert_record(gains), expert_gains=cfg.expert_gains,
                dataset=dict(episodes=data.episodes, states=data.states,
                             expert_episodes=int((data.source == 0).sum())),
                epochs=int(sum(f["epochs"] for f in fits)),
                gradient_steps=int(sum(f["gradient_steps"] for f in fits)),
                time_capped_fits=int(capped), device=dev.type,
                validation_loss=fits[-1]["best_val"],
                validation_loss_units="MSE of u / (expert u std per axis)",
                fits=[{k: v for k, v in f.items() if k != "config"} for f in fits],
                dagger=dagger, config=asdict(cfg), train_seconds=seconds,
                torch=torch.__version__, git_commit=git_commit(), git=git_state(),
                u_scale=model.u_scale.tolist(), seed=cfg.seed,
                parameters=int(sum(p.numel() for p in model.parameters())))
    return model, meta
