"""Ray for the training work: one way to start or join it, used by the sweep and by sharded demo
generation.

Locally Ray starts on loopback only (every Ray process listens and connects on 127.0.0.1; no
dashboard, no usage reporting), with ``num_cpus`` CPUs. With ``address`` it joins a running
cluster (``ray start --head`` on one host, ``ray start --address=HEAD:6379`` on the others, with
``RAY_AUTH_MODE=token`` and one token on every host and for the driver: Ray 2.60 starts a
cluster with token authentication) and uses that cluster's CPUs. Ray gives each task or trial of
one CPU ``OMP_NUM_THREADS=1``; torch is set to one thread by the trainers themselves.
"""

from __future__ import annotations

import contextlib
import os

#: Ray's usage statistics would be sent to an outside address: never
os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
_NO_CLUSTER = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
_NICENESS = "RAY_worker_niceness"


@contextlib.contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None):
    """Ray for the ``with`` block: a local Ray (``address`` None) or a connection to a cluster,
    shut down afterwards. Inside a running Ray session, that session is used as it is."""
    import ray

    if ray.is_initialized():
        yield
        return
    if address:
        ray.init(address=address, logging_level="ERROR", log_to_driver=False)
        try:
            yield
        finally:
            ray.shutdown()
        return
    # Ray replaces 127.0.0.1 by the address of the interface that routes to the internet
    # unless it runs "without clusters" (its setting for Windows and macOS): read when Ray
    # resolves the node address, and by the processes it starts (pinned in requirements.txt).
    # Both are restored afterwards, so that a later `ray start` from this process can cluster.
    import ray._private.ray_constants as ray_constants

    saved = (
        {k: os.environ.get(k) for k in (_NO_CLUSTER, _NICENESS)},
        ray_constants.ENABLE_RAY_CLUSTER,
    )
    os.environ[_NO_CLUSTER] = "0"
    # Ray runs its workers at niceness 15: on a busy machine the trials would starve
    os.environ[_NICENESS] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        ray.init(
            num_cpus=num_cpus or os.cpu_count() or 1,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            logging_level="ERROR",
            log_to_driver=False,
        )
        yield
    finally:
        ray.shutdown()
        for key, value in saved[0].items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        ray_constants.ENABLE_RAY_CLUSTER = saved[1]
