"""The policy file: network weights (``.npz``) + JSON metadata, loaded without unpickling.

A policy is two files side by side, ``NAME.json`` (the one you pass around) and ``NAME.npz``::

    {
      "format": "acrl-policy", "version": 1,
      "kind": "expert" | "distilled",          # expert observes (s, lambda), distilled s only
      "observation": {"layout": ["x", "y", "lambda:red", "lambda:blue"],
                      "position_scale": 10.0, "lambda_scale": 10.0},
      "regions": ["red", "blue"],
      "architecture": {"type": "squashed_gaussian_mlp", "activation": "relu",
                       "hidden": [64, 64], "obs_dim": 4, "action_dim": 2},
      "weights": {"file": "NAME.npz", "sha256": "..."},
      "task": {...}, "training": {...}          # provenance, free-form
    }

The observation fed to the network is ``[x / position_scale, y / position_scale,
lambda_i / lambda_scale ...]`` in layout order. Architectures:

* ``squashed_gaussian_mlp`` (SB3 SAC actor): ``hidden.K.{weight,bias}``, ``mu.*``,
  ``log_std.*`` (state dependent, clipped to [-20, 2]); action ``tanh(mu + std * eps)``.
* ``gaussian_mlp`` (SB3 PPO actor): ``hidden.K.*``, ``mu.*`` and a state-free ``log_std``
  vector; action ``mu + std * eps``.
* ``categorical_direction_mlp`` (the GAIL learner, SB3 PPO with a ``Discrete(K)`` action):
  ``hidden.K.*`` and ``logits.*`` over ``directions`` = K angular bins; the action is bin k with
  probability softmax(logits)_k, at an angle uniform within the bin,
  ``theta = (k + u) * 2 pi / K``, u ~ U[0, 1) (``deterministic``: the most likely bin's centre).
  A distribution over directions can be multimodal, which a Gaussian cannot: see ``gail.py``.

Either way the 2-d output is a direction; :meth:`Policy.act` returns it at unit length, as the
simulator applies it. Inference is numpy only (no torch needed to serve a policy).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "acrl-policy"
VERSION = 1
ARCHITECTURES = ("squashed_gaussian_mlp", "gaussian_mlp", "categorical_direction_mlp")
ACTIVATIONS = {"relu": lambda x: np.maximum(x, 0.0), "tanh": np.tanh}
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class PolicyFileError(ValueError):
    """A policy file that cannot be used; the message names the file and what is wrong."""


def observation_layout(region_names: list[str], expert: bool) -> list[str]:
    return ["x", "y"] + ([f"lambda:{n}" for n in region_names] if expert else [])


@dataclass
class Policy:
    """A loaded (or freshly built) policy: metadata plus numpy weights."""

    metadata: dict[str, Any]
    weights: dict[str, np.ndarray]
    path: str = "<memory>"
    _layers: list[tuple[np.ndarray, np.ndarray]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        arch = self.metadata["architecture"]
        n = len(arch["hidden"])
        w = self.weights
        # transposed once, so a forward pass is h @ W + b
        self._layers = [
            (np.ascontiguousarray(w[f"hidden.{k}.weight"].T), w[f"hidden.{k}.bias"])
            for k in range(n)
        ]
        self._act = ACTIVATIONS[arch["activation"]]
        self._squashed = arch["type"] == "squashed_gaussian_mlp"
        self._categorical = arch["type"] == "categorical_direction_mlp"
        head = "logits" if self._categorical else "mu"
        self._mu = (np.ascontiguousarray(w[f"{head}.weight"].T), w[f"{head}.bias"])
        if self._squashed:
            self._log_std = (np.ascontiguousarray(w["log_std.weight"].T), w["log_std.bias"])
        self.position_scale = float(self.metadata["observation"]["position_scale"])
        self.lambda_scale = float(self.metadata["observation"]["lambda_scale"])

    @property
    def kind(self) -> str:
        return self.metadata["kind"]

    @property
    def is_expert(self) -> bool:
        return self.kind == "expert"

    @property
    def regions(self) -> list[str]:
        return list(self.metadata["regions"])

    def observe(self, states: np.ndarray, lambdas: np.ndarray | None = None) -> np.ndarray:
        """The network input for positions ``(N, 2)`` and, for an expert, lambda ``(N, m)``."""
        obs = np.asarray(states, dtype=np.float64) / self.position_scale
        if self.is_expert:
            if lambdas is None:
                raise ValueError(f"{self.path}: an expert policy needs lambda")
            obs = np.concatenate([obs, np.asarray(lambdas) / self.lambda_scale], axis=-1)
        return obs

    def _head(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = np.asarray(obs, dtype=np.float64)
        for w, b in self._layers:
            h = self._act(h @ w + b)
        return h, h @ self._mu[0] + self._mu[1]

    def direction_probabilities(self, obs: np.ndarray) -> np.ndarray:
        """``(N, K)`` bin probabilities of a ``categorical_direction_mlp``."""
        if not self._categorical:
            raise ValueError(f"{self.path}: not a categorical direction policy")
        logits = self._head(obs)[1]
        p = np.exp(logits - logits.max(axis=-1, keepdims=True))
        return p / p.sum(axis=-1, keepdims=True)

    def distribution(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and log-std of the Gaussian (before any tanh squashing), batched."""
        if self._categorical:
            raise ValueError(f"{self.path}: a categorical policy has no Gaussian")
        h, mu = self._head(obs)
        if self._squashed:
            log_std = np.clip(h @ self._log_std[0] + self._log_std[1], LOG_STD_MIN, LOG_STD_MAX)
        else:
            log_std = np.broadcast_to(self.weights["log_std"], mu.shape)
        return mu, log_std

    def raw_action(
        self, obs: np.ndarray, rng: np.random.Generator | None, deterministic: bool = False
    ) -> np.ndarray:
        """The network's action (``rng`` draws the noise unless ``deterministic``)."""
        if self._categorical:
            p = self.direction_probabilities(obs)
            k_dirs = p.shape[-1]
            if deterministic:
                theta = (p.argmax(axis=-1) + 0.5) * (2 * np.pi / k_dirs)
            else:
                u = rng.random(p.shape[:-1] + (1,))
                k = np.minimum((u > p.cumsum(axis=-1)).sum(axis=-1), k_dirs - 1)
                theta = (k + rng.random(k.shape)) * (2 * np.pi / k_dirs)
            return np.stack([np.cos(theta), np.sin(theta)], axis=-1)
        mu, log_std = self.distribution(obs)
        a = mu if deterministic else mu + np.exp(log_std) * rng.standard_normal(mu.shape)
        return np.tanh(a) if self._squashed else a

    def act(
        self,
        states: np.ndarray,
        lambdas: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        deterministic: bool = False,
    ) -> np.ndarray:
        """Unit-length directions for a batch of positions (and lambda, for an expert)."""
        a = self.raw_action(self.observe(states, lambdas), rng, deterministic)
        norm = np.sqrt((a * a).sum(axis=-1, keepdims=True))
        zero = norm <= 1e-12
        out = a / np.where(zero, 1.0, norm)
        if zero.any():  # a network output of exactly 0 has no direction: take +x
            out[zero[..., 0]] = (1.0, 0.0)
        return out


def make_metadata(
    kind: str,
    region_names: list[str],
    architecture: dict[str, Any],
    position_scale: float,
    lambda_scale: float,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Metadata for a new policy of ``kind`` (``expert`` or ``distilled``)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "kind": kind,
        "observation": {
            "layout": observation_layout(region_names, kind == "expert"),
            "position_scale": float(position_scale),
            "lambda_scale": float(lambda_scale),
        },
        "regions": list(region_names),
        "architecture": architecture,
        **(extra or {}),
    }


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


def _atomic_write(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_policy(policy: Policy, path: str | os.PathLike) -> Path:
    """Write ``path`` (``.json``) and its ``.npz`` beside it, each atomically."""
    json_path = Path(path)
    if json_path.suffix != ".json":
        raise PolicyFileError(f"{json_path}: a policy file name must end in .json")
    json_path.parent.mkdir(parents=True, exist_ok=True)
    npz_path = json_path.with_suffix(".npz")
    arrays = {k: np.asarray(v, dtype=np.float32) for k, v in policy.weights.items()}
    _atomic_write(npz_path, lambda f: np.savez(f, **arrays))
    meta = dict(policy.metadata)
    meta["weights"] = {
        "file": npz_path.name,
        "sha256": hashlib.sha256(npz_path.read_bytes()).hexdigest(),
        "tensors": {k: list(v.shape) for k, v in arrays.items()},
    }
    text = json.dumps(meta, indent=2, sort_keys=True) + "\n"
    _atomic_write(json_path, lambda f: f.write(text.encode()))
    return json_path


def _expected_shapes(arch: dict[str, Any]) -> dict[str, tuple[int, ...]]:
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


def load_policy(path: str | os.PathLike, num_regions: int | None = None) -> Policy:
    """Load and validate a policy file; ``num_regions`` checks it fits the task's regions."""
    p = Path(path)
    try:
        meta = json.loads(p.read_text())
    except OSError as exc:
        raise PolicyFileError(f"{p}: cannot read policy file ({exc.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyFileError(f"{p}: not a policy JSON file ({exc})") from None
    try:
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise PolicyFileError(f"format is not {FORMAT!r}")
        if meta.get("version") != VERSION:
            raise PolicyFileError(f"version {meta.get('version')!r}, this reader knows {VERSION}")
        kind, arch, obs = meta["kind"], meta["architecture"], meta["observation"]
        regions = meta["regions"]
        if kind not in ("expert", "distilled"):
            raise PolicyFileError(f"kind {kind!r} is neither expert nor distilled")
        if arch.get("type") not in ARCHITECTURES or arch.get("activation") not in ACTIVATIONS:
            raise PolicyFileError(
                f"unknown architecture {arch.get('type')}/{arch.get('activation')}"
            )
        if obs["layout"] != observation_layout(regions, kind == "expert"):
            raise PolicyFileError(f"observation layout {obs['layout']} does not match {kind}")
        if arch["obs_dim"] != len(obs["layout"]) or arch["action_dim"] != 2:
            raise PolicyFileError("architecture obs_dim/action_dim do not match the layout")
        if num_regions is not None and len(regions) != num_regions:
            raise PolicyFileError(
                f"policy is for {len(regions)} region(s) {regions}, the task has {num_regions}"
            )
        npz = p.parent / meta["weights"]["file"]
        try:
            blob = npz.read_bytes()
        except OSError as exc:
            raise PolicyFileError(f"cannot read weights {npz.name} ({exc.strerror})") from None
        if hashlib.sha256(blob).hexdigest() != meta["weights"]["sha256"]:
            raise PolicyFileError(f"weights {npz.name} do not match their sha256 (truncated?)")
        with np.load(npz, allow_pickle=False) as data:
            weights = {k: data[k].astype(np.float64) for k in data.files}
        expected = _expected_shapes(arch)
        got = {k: tuple(v.shape) for k, v in weights.items()}
        if got != expected:
            raise PolicyFileError(f"weights {sorted(got.items())} do not match the architecture")
    except PolicyFileError as exc:
        raise PolicyFileError(f"{p}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyFileError(f"{p}: malformed metadata or weights ({exc!r})") from None
    return Policy(meta, weights, str(p))
