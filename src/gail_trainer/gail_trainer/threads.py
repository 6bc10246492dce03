"""One setting for a trainer's threads: torch's intra-op pool and numpy's BLAS pool.

The machine has 2 cores and the main job runs two trainings side by side, so each process keeps
to ``n`` threads in both pools (the profiles' ``torch_threads``, 1). numpy's OpenBLAS otherwise
starts a thread per core, which slows the recurrent training's small matmuls when another
training holds the other core (measured: ``docs/experiments``). threadpoolctl sets the pool of
the BLAS already loaded, so the limit holds however numpy was imported. :func:`one_blas_thread`
is the same limit for a block only (the demo generator's rollout, whose bytes must not depend
on the thread count).
"""

from __future__ import annotations

from threadpoolctl import threadpool_limits


def one_blas_thread() -> threadpool_limits:
    """A ``with`` block whose BLAS products run on one thread, restored after it."""
    return threadpool_limits(limits=1, user_api="blas")


def set_threads(n: int) -> None:
    """Limit torch's intra-op threads and the BLAS threads of this process to ``n``."""
    import torch  # here, not at import: the demo generator (and its Ray workers) needs no torch

    torch.set_num_threads(n)
    threadpool_limits(limits=n, user_api="blas")
