"""An untrained policy of the policy-file format: random weights, for tests, benches and a
first graph run before any training."""

from __future__ import annotations

import numpy as np

from acrl_policy.policy_file import Policy, make_metadata


def random_policy(
    region_names: list[str],
    expert: bool = True,
    hidden: tuple[int, ...] = (64, 64),
    seed: int = 0,
    position_scale: float = 10.0,
    lambda_scale: float = 10.0,
) -> Policy:
    """An untrained squashed-Gaussian MLP with random weights (for tests and a first graph run)."""
    rng = np.random.default_rng(seed)
    obs_dim = 2 + (len(region_names) if expert else 0)
    sizes = [obs_dim, *hidden]
    weights: dict[str, np.ndarray] = {}
    for k in range(len(hidden)):
        bound = 1.0 / np.sqrt(sizes[k])
        weights[f"hidden.{k}.weight"] = rng.uniform(-bound, bound, (sizes[k + 1], sizes[k]))
        weights[f"hidden.{k}.bias"] = rng.uniform(-bound, bound, sizes[k + 1])
    bound = 1.0 / np.sqrt(sizes[-1])
    for head in ("mu", "log_std"):
        weights[f"{head}.weight"] = rng.uniform(-bound, bound, (2, sizes[-1]))
        weights[f"{head}.bias"] = rng.uniform(-bound, bound, 2)
    arch = {
        "type": "squashed_gaussian_mlp",
        "activation": "relu",
        "hidden": list(hidden),
        "obs_dim": obs_dim,
        "action_dim": 2,
    }
    meta = make_metadata(
        "expert" if expert else "distilled",
        region_names,
        arch,
        position_scale,
        lambda_scale,
        {"training": {"algorithm": "none (random weights)", "seed": seed}},
    )
    return Policy(meta, weights)
