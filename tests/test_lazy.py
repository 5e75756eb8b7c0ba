"""crazyflock._lazy.Lazy: a kernel module imported at the first use of one of its names."""

from __future__ import annotations

import subprocess
import sys

import pytest


def test_lazy_imports_at_first_use_and_serves_the_modules_names():
    code = ("import sys; from crazyflock._lazy import Lazy; k = Lazy('crazyflock._comm_kernels'); "
            "before = 'crazyflock._comm_kernels' in sys.modules; f = k.in_range_kernel; "
            "import crazyflock._comm_kernels as m; "
            "print(before, f is m.in_range_kernel, 'in_range_kernel' in vars(k))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["False", "True", "True"], out.stderr[-2000:]


def test_lazy_unknown_name_is_an_attribute_error():
    from crazyflock._lazy import Lazy

    k = Lazy("crazyflock.errors")
    assert k.UserError.__name__ == "UserError"
    with pytest.raises(AttributeError, match="'crazyflock.errors' has no attribute 'nope'"):
        _ = k.nope
