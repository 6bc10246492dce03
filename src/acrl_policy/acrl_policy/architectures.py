"""The architectures a policy file may name, the kinds each may serve, and the weight arrays
each must have. No ROS, no torch.

What each architecture computes is in :mod:`acrl_policy.policy_file`, which checks a file's
weights against :func:`expected_shapes` before it builds a :class:`~acrl_policy.policy_file.Policy`.
"""

from __future__ import annotations

from typing import Any

ARCHITECTURES = (
    "squashed_gaussian_mlp",
    "gaussian_mlp",
    "categorical_direction_mlp",
    "categorical_direction_gru",
    "gaussian_gru",
    "integrator_mlp",
)
#: expert: pi(s, lambda); distilled: memoryless pi(s); recurrent: pi(s_t | s_0..s_t)
KINDS = ("expert", "distilled", "recurrent")
#: the architecture a kind may have
KIND_ARCHITECTURES = {
    "expert": ARCHITECTURES[:3],
    "distilled": ARCHITECTURES[:3],
    "recurrent": ("categorical_direction_gru", "gaussian_gru", "integrator_mlp"),
}


def expected_shapes(arch: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    """The name and shape of every weight array an architecture has (the file holds exactly
    these)."""
    if arch["type"] == "gaussian_gru":
        h, a = int(arch["hidden_size"]), int(arch["action_dim"])
        width = int(arch.get("head_hidden") or 0)
        shapes = {
            "gru.weight_ih": (3 * h, arch["obs_dim"]),
            "gru.weight_hh": (3 * h, h),
            "gru.bias_ih": (3 * h,),
            "gru.bias_hh": (3 * h,),
            "mu.weight": (a, width or h),
            "mu.bias": (a,),
        }
        if width:  # a tanh layer over [hidden state, input] before the mean
            shapes["head.weight"] = (width, h + arch["obs_dim"])
            shapes["head.bias"] = (width,)
        return shapes
    if arch["type"] == "integrator_mlp":
        m, k, a = int(arch["memory_size"]), int(arch["obs_dim"]), int(arch["action_dim"])
        sizes = [k + m, *arch["hidden"]]
        shapes = {
            "memory.weight_hh": (m, m),
            "memory.weight_ih": (m, k),
            "memory.bias": (m,),
        }
        for i in range(len(arch["hidden"])):
            shapes[f"hidden.{i}.weight"] = (sizes[i + 1], sizes[i])
            shapes[f"hidden.{i}.bias"] = (sizes[i + 1],)
        shapes["mu.weight"], shapes["mu.bias"] = (a, sizes[-1]), (a,)
        return shapes
    if arch["type"] == "categorical_direction_gru":
        h, k = int(arch["hidden_size"]), int(arch["directions"])
        shapes = {
            "gru.weight_ih": (3 * h, arch["obs_dim"]),
            "gru.weight_hh": (3 * h, h),
            "gru.bias_ih": (3 * h,),
            "gru.bias_hh": (3 * h,),
            "logits.weight": (k, h),
            "logits.bias": (k,),
        }
        width = int(arch.get("head_hidden") or 0)
        if width:  # a tanh layer over [hidden state, input] before the logits
            shapes["head.weight"] = (width, h + arch["obs_dim"])
            shapes["head.bias"] = (width,)
            shapes["logits.weight"] = (k, width)
        return shapes
    sizes = [arch["obs_dim"], *arch["hidden"]]
    shapes: dict[str, tuple[int, ...]] = {}
    for k in range(len(arch["hidden"])):
        shapes[f"hidden.{k}.weight"] = (sizes[k + 1], sizes[k])
        shapes[f"hidden.{k}.bias"] = (sizes[k + 1],)
    a = arch["action_dim"]
    if arch["type"] == "categorical_direction_mlp":
        k = int(arch["directions"])
        shapes["logits.weight"], shapes["logits.bias"] = (k, sizes[-1]), (k,)
        return shapes
    shapes["mu.weight"], shapes["mu.bias"] = (a, sizes[-1]), (a,)
    if arch["type"] == "squashed_gaussian_mlp":
        shapes["log_std.weight"], shapes["log_std.bias"] = (a, sizes[-1]), (a,)
    else:
        shapes["log_std"] = (a,)
    return shapes
