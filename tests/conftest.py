import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
# numba's default threading layer here is OpenMP, sharing torch's libgomp: the first prange kernel
# (the fused expert, evaluate's ExpertController cells) raised torch's intra-op threads from 1 to
# numba's 2 for the rest of the process, and on the loaded 2-core machine every later torch test
# ran 10-60x slower (test_rollout's dagger test 5 s alone, 147 s after test_sim_cli's expert
# cell). workqueue is numba's own thread pool: the same kernels and results, torch left alone.
os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")


import pytest  # noqa: E402  (after the environment above: numba and torch read it at import)


@pytest.fixture
def cli_here(capsys):
    """`crazyflock ARGS` in this process (no interpreter, torch or numba start-up): returns
    (exit code, stderr); argparse's own errors exit as the command would."""
    from crazyflock.cli import main

    def run(*args):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code
        return code, capsys.readouterr().err
    return run


@pytest.fixture
def train_here(cli_here):
    """`crazyflock train ARGS` in this process; returns its exit code. Puts back what train sets
    process-wide for its own determinism (torch's threads, deterministic-algorithms mode)."""
    torch = pytest.importorskip("torch")

    def run(*args):
        threads = torch.get_num_threads()
        mode = (torch.are_deterministic_algorithms_enabled(),
                torch.is_deterministic_algorithms_warn_only_enabled())
        try:
            return cli_here("train", *args)[0]
        finally:
            torch.set_num_threads(threads)
            torch.use_deterministic_algorithms(mode[0], warn_only=mode[1])
    return run
