import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
# numba's default threading layer here is OpenMP, sharing torch's libgomp: the first prange kernel
# (the fused expert, evaluate's ExpertController cells) raised torch's intra-op threads from 1 to
# numba's 2 for the rest of the process, and on the loaded 2-core machine every later torch test
# ran 10-60x slower (test_rollout's dagger test 5 s alone, 147 s after test_sim_cli's expert
# cell). workqueue is numba's own thread pool: the same kernels and results, torch left alone.
os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")
