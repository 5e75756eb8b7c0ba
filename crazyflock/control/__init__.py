"""Hand-written controllers: the centralized expert (the teacher) and the Olfati-Saber baseline."""


def use_batch_kernel(backend: str, p) -> bool:
    """Whether a controller's action runs its numba batch kernel rather than numpy: backend
    "numba" (which takes `(B, N, 2)` batches only) or "auto" on a batch; "numpy" or "auto" on
    anything else runs numpy. A ValueError for any other backend."""
    if backend == "numba" or (backend == "auto" and p.ndim == 3):
        if p.ndim != 3:
            raise ValueError(f"backend 'numba' takes (B, N, 2) arrays, got shape {p.shape}")
        return True
    if backend not in ("numpy", "auto"):
        raise ValueError(f"backend: 'auto', 'numpy' or 'numba', not {backend!r}")
    return False
