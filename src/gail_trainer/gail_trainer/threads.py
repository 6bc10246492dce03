"""One setting for a trainer's threads: torch's intra-op pool and numpy's BLAS pool.

The machine has 2 cores and the main job runs two trainings side by side, so each process keeps
to ``n`` threads in both pools (the profiles' ``torch_threads``, 1). numpy's OpenBLAS otherwise
starts a thread per core: in the recurrent training, where numpy runs the GRU scan's small
matmuls, one batch (32 runs x 1,000 steps, forward and backward, with the scan's earlier
backward) took 0.334-0.340 s with it against 0.287-0.304 s with one thread, with another
training on the other core (2026-12-17). threadpoolctl sets the pool of the BLAS already
loaded, so the limit holds however numpy was imported.
"""

from __future__ import annotations

import torch
from threadpoolctl import threadpool_limits


def set_threads(n: int) -> None:
    """Limit torch's intra-op threads and the BLAS threads of this process to ``n``."""
    torch.set_num_threads(n)
    threadpool_limits(limits=n, user_api="blas")
