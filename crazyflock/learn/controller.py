"""`TorchController`: a trained model folder as a `Controller` (docs/architecture.md).

Runs exactly what would run on board: each robot's `DroneStep` on its own observation, its own
memory and the messages it heard through `crazyflock.comm.Radio` (loss-free by default), for
B episodes x N robots in one batched call per tick.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from crazyflock.comm import Radio
from crazyflock.errors import UserError
from crazyflock.learn import checkpoint
from crazyflock.observe import observe
from crazyflock.policy import precision_dtype


class TorchController:
    """`TorchController("models/stgnn_l3")`; `reset(scenario, batch, seed)`, then one call per
    tick: `u = ctrl(p, v, p_r, v_r, obstacles)` -> `(B, N, 2)` (or `(N, 2)` for one swarm)."""

    def __init__(self, path, loss: float = 0.0, latency: int = 0, max_age: int = 5,
                 model=None, metadata=None, precision: str = "float32"):
        """precision "float64" widens the weights and every tensor (and the radio's messages):
        the reference a float64 ONNX export is compared with in closed loop (docs/policy.md)."""
        self.dtype = precision_dtype(precision)
        if model is None:
            model, metadata = checkpoint.load(path)
        if precision == "float64":
            model = model.double()
        self.model, self.metadata = model.eval(), dict(metadata or {})
        self.step = model.drone_step().eval()
        self.name = Path(path).name if path is not None else f"{model.kind}_l{model.L}"
        self.loss, self.latency, self.max_age = loss, latency, max_age
        self.radio = None

    @classmethod
    def from_model(cls, model, name: str | None = None, **kw) -> "TorchController":
        """Wrap an in-memory model (used by DAgger while training)."""
        ctrl = cls(None, model=model, metadata={}, **kw)
        ctrl.name = name or ctrl.name
        return ctrl

    def reset(self, scenario, batch: int, seed: int) -> None:
        for key, have in (("dt", scenario.dt), ("rc", scenario.rc)):
            want = self.metadata.get(key)
            if want is not None and abs(float(want) - float(have)) > 1e-9:
                raise UserError(f"{self.name}: model trained with {key} = {want}, the scenario "
                                f"has {key} = {have}")
        self.n, self.batch, self.rc = scenario.n, int(batch), scenario.rc
        self.radio = Radio(self.n, self.step.message_dim, rc=self.rc, batch_shape=(self.batch,),
                           loss=self.loss, latency=self.latency, max_age=self.max_age,
                           seed=seed, dtype=self.dtype)
        self.memory = self.model.initial_memory(self.batch * self.n, dtype=self.model.obs_mean.dtype)

    def __call__(self, p, v, p_r, v_r, obstacles) -> np.ndarray:
        if self.radio is None:
            raise RuntimeError("TorchController: call reset(scenario, batch, seed) first")
        p = np.asarray(p, dtype=np.float64)
        single = p.ndim == 2
        shape = (self.batch, self.n)
        p = p.reshape(shape + (2,))
        v = np.asarray(v, dtype=np.float64).reshape(shape + (2,))
        p_r = np.broadcast_to(np.asarray(p_r, dtype=np.float64), (self.batch, 2))
        v_r = np.broadcast_to(np.asarray(v_r, dtype=np.float64), (self.batch, 2))
        X = observe(p, v, p_r, v_r, obstacles, self.rc).astype(self.dtype)
        inbox, mask = self.radio.receive(p)
        d = self.batch * self.n
        with torch.no_grad():
            u, msg, self.memory = self.step(torch.from_numpy(X.reshape(d, -1)), self.memory,
                                            torch.from_numpy(inbox.reshape(d, -1, inbox.shape[-1])),
                                            torch.from_numpy(mask.reshape(d, -1)))
        self.radio.send(msg.numpy().reshape(shape + (-1,)))
        u = u.numpy().astype(np.float64).reshape(shape + (2,))
        return u[0] if single else u
