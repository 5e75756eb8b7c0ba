"""A module imported on first use, for the numba kernel modules called every tick.

Importing numba takes about a second, so modules that merely may run a kernel (comm, observe,
the station's safety / shaping / recorder) do not import their kernels at import time. An import
statement inside the per-tick function costs 2-6 us a call, though, and a tick makes a dozen such
calls; `Lazy` imports once and then serves the module's names as plain attributes.
"""

from __future__ import annotations

import importlib


class Lazy:
    """`Lazy("pkg.mod").name` is `pkg.mod.name`; pkg.mod is imported at the first access."""

    def __init__(self, module: str):
        self._module = module

    def __getattr__(self, name: str):
        # called only while `name` is not an attribute yet: import, then keep every name as ours
        self.__dict__.update(vars(importlib.import_module(self._module)))
        try:
            return self.__dict__[name]
        except KeyError:
            raise AttributeError(f"module {self._module!r} has no attribute {name!r}") from None
