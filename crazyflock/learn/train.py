"""Supervised fitting of a FlockNet to expert labels (one readable loop, CleanRL style).

L2 loss on the action (in units of the dataset's action std), Adam, exponential lr decay per
epoch, early stopping on held-out *episodes* (ticks of one episode are too correlated to split),
the best validation state restored. Each epoch draws every `stride`-th visited tick of every
training episode with a fresh random phase: epochs stay cheap yet see different ticks.

The budget is epochs (`FitConfig.epochs`), never wall-clock: with the same data, config and seed
(and a fixed number of torch threads) a fit gives bit-identical weights on CPU. `max_seconds` is
only an optional safety cap; a fit it cuts short is recorded with stop = "time cap".
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from tqdm import tqdm

from crazyflock.learn.data import Dataset
from crazyflock.learn.models import FlockNet

DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class FitConfig:
    epochs: int = 30           # the budget; early stopping may end sooner
    lr: float = 1e-3
    lr_decay: float = 0.97     # per epoch (ExponentialLR gamma)
    batch: int = 32            # swarm-ticks per step (x N robots each)
    stride: int = 10           # every 10th tick (0.1 s) per epoch, random phase
    val_stride: int = 10
    val_every: int = 6         # every 6th episode is held out
    patience: int = 8          # epochs without a better validation loss
    min_delta: float = 1e-4    # relative improvement that counts as better
    max_seconds: float | None = None   # optional wall-clock safety cap (None: none)
    seed: int = 0


def split(data: Dataset, every: int):
    e = np.arange(data.episodes)
    val = e % every == every - 1
    return e[~val], e[val]


def set_normalization(model: FlockNet, data: Dataset) -> None:
    """Robust input standardization and action scale from the data (stored as buffers):
    mean/std of each feature after clipping it to its 0.5..99.5 percentiles."""
    X = data.X[data.alive].reshape(-1, data.X.shape[-1]).astype(np.float64)
    lo, hi = np.percentile(X, [0.5, 99.5], axis=0)
    Xc = np.clip(X, lo, hi)
    U = data.U[data.alive].reshape(-1, 2).astype(np.float64)
    with torch.no_grad():
        model.obs_mean.copy_(torch.as_tensor(Xc.mean(0)))
        model.obs_std.copy_(torch.as_tensor(np.maximum(Xc.std(0), 1e-3)))
        model.u_scale.copy_(torch.as_tensor(np.maximum(U.std(0), 1e-3)))


def resolve_device(device: str = "auto") -> torch.device:
    """"auto" is cuda when torch sees a GPU, else cpu; "cuda" without one is a ValueError."""
    if device not in DEVICES:
        raise ValueError(f"device: expected one of {', '.join(DEVICES)}, got {device!r}")
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: cuda requested but torch sees no CUDA GPU (use cpu or auto)")
    return torch.device(device)


def _loss(model, data, e, t):
    X, adj, reset, U = data.windows(e, t, model.L)
    dev = model.u_scale.device
    u = model.forward_window(torch.from_numpy(X).to(dev), torch.from_numpy(adj).to(dev),
                             torch.from_numpy(reset).to(dev) if reset.any() else None)
    return (((u - torch.from_numpy(U).to(dev)) / model.u_scale) ** 2).mean()


def evaluate_loss(model, data: Dataset, episodes, stride: int, batch: int = 64) -> float:
    sub = data.subset(episodes)
    e, t = sub.indices(stride)
    if len(e) == 0:
        return float("nan")
    total = 0.0
    with torch.no_grad():
        for k in range(0, len(e), batch):
            total += float(_loss(model, sub, e[k:k + batch], t[k:k + batch])) * len(e[k:k + batch])
    return total / len(e)


def fit(model: FlockNet, data: Dataset, cfg: FitConfig = FitConfig(), desc: str = "train",
        progress: bool | None = None, log=None) -> dict:
    """Fit in place on the model's device; returns a record (epochs and gradient steps run,
    best/last losses, seconds, stop reason: "max epochs", "early stopping" or "time cap")."""
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    train_e, val_e = split(data, cfg.val_every)
    if len(val_e) == 0:
        raise ValueError(f"need at least {cfg.val_every} episodes for a held-out split")
    tr = data.subset(train_e)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_decay)
    best, best_state, bad, stop = float("inf"), None, 0, "max epochs"
    t0 = time.perf_counter()
    history, steps = [], 0
    with tqdm(total=cfg.epochs, desc=desc, unit="epoch", disable=None if progress is None
              else not progress, leave=False) as bar:
        for epoch in range(cfg.epochs):
            model.train()
            e, t = tr.indices(cfg.stride, rng)
            order = rng.permutation(len(e))
            run = 0.0
            for k in range(0, len(order), cfg.batch):
                idx = order[k:k + cfg.batch]
                loss = _loss(model, tr, e[idx], t[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                steps += 1
                run += float(loss.detach()) * len(idx)
            sched.step()
            model.eval()
            val = evaluate_loss(model, data, val_e, cfg.val_stride)
            train_loss = run / max(len(order), 1)
            history.append((train_loss, val))
            if val < best * (1 - cfg.min_delta):
                best, bad = val, 0
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            else:
                bad += 1
            bar.set_postfix(loss=f"{train_loss:.4g}", val=f"{val:.4g}", best=f"{best:.4g}",
                            refresh=False)
            bar.update(1)
            if log is not None:
                log(f"{desc} epoch {epoch + 1}: train {train_loss:.5f} val {val:.5f} "
                    f"lr {sched.get_last_lr()[0]:.2e} {time.perf_counter() - t0:.0f}s")
            if bad >= cfg.patience:
                stop = "early stopping"
                break
            if cfg.max_seconds is not None and time.perf_counter() - t0 > cfg.max_seconds:
                stop = "time cap"
                break
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return dict(epochs=len(history), gradient_steps=steps, best_val=best,
                last_train=history[-1][0] if history else None,
                seconds=time.perf_counter() - t0, stop=stop, train_states=int(tr.states),
                val_episodes=int(len(val_e)), config=asdict(cfg))
