"""The policy file: network weights (``.npz``) + JSON metadata, loaded without unpickling.

A policy is two files side by side, ``NAME.json`` (the one you pass around) and ``NAME.npz``::

    {
      "format": "acrl-policy", "version": 1,
      "kind": "expert" | "distilled" | "recurrent",  # expert observes (s, lambda), the others s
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
  With ``position_tiles`` (``{"tilings": T, "cells": C}``) the input is a tile coding of the
  position in place of it (:func:`position_tiles`): T grids of C cells a side over the square,
  grid j shifted by ``(j / T, 3 j / T) mod 1`` of a cell, one indicator per tile (``obs_dim``
  T (C + 1)^2). With ``hidden: []`` the logits are linear in the tiles, a local policy class
  that resolves the region edges at the tile width (``gail.py``).

* ``categorical_direction_gru`` (kind ``recurrent``, the sequence-BC learner): a GRU cell of
  ``hidden_size`` H over the position and, when the architecture has ``region_inputs``
  (``{"centers": [[x, y], ...], "radii": [...]}``, one per region, in world units), features of
  the position that resolve the region edges: ``1[|s - c_i| <= R_i]`` for every region, then
  ``clip((|s - c_i| - R_i) / R_i, -1, 1)`` for every region (``obs_dim`` 2 + 2m). They are
  functions of the pose alone. ``gru.weight_ih (3H, obs_dim)``, ``gru.weight_hh (3H, H)``,
  ``gru.bias_ih``, ``gru.bias_hh (3H,)`` in torch's ``nn.GRU`` gate order (r, z, n), then
  ``logits.*`` from the new hidden state, sampled like ``categorical_direction_mlp``. It keeps
  one hidden state per run (:meth:`Policy.initial_memory`, zeros at a run's step 0) that
  :meth:`Policy.act` advances by exactly one step per call: the policy's memory of the pose
  history, in place of lambda.

* ``gaussian_gru`` (kind ``recurrent``, a task policy's sequence-BC learner): the same GRU cell,
  then ``mu.*`` (``(action_dim, H)``) from the new hidden state, or with ``head_hidden`` W from
  ``tanh(head [h_t, x_t])`` (``head.weight (W, H + obs_dim)``, ``mu.weight (action_dim, W)``);
  the action is ``tanh(mu)``, the fitted mean (no sampling).

* ``integrator_mlp`` (kind ``recurrent``, a task policy's integrator learner): a memory of
  ``memory_size`` M rectified linear integrator units, ``m_t = max(0, U m_(t-1) + W x_t + b)``
  from step 1 on and ``m_0 = 0`` (``memory.weight_hh`` U ``(M, M)``, ``memory.weight_ih`` W
  ``(M, obs_dim)``, ``memory.bias`` b ``(M,)``), then an MLP over ``[x_t, m_t]``
  (``hidden.K.*``, the first ``(hidden[0], obs_dim + M)``) and ``mu.*``; the action is
  ``tanh(mu)``. Algorithm 2 with T_0 = 1 is such a unit whenever the constraint rewards are
  linear in the features: a memory that can hold what lambda holds. The memory array is
  ``(N, M + 1)``: the units, then 1 once the run has taken its first step.

Every kind's 2-d output is a direction; :meth:`Policy.act` returns it at unit length, as the
simulator applies it. Inference is numpy only (no torch needed to serve a policy).

**Task policies** (a task of ``acrl_sim.tasks``, :mod:`acrl_policy.task_policy`) carry
``"task_api": {"name", "features", "action_names", "action_low", "action_high"}``: the network
reads the task's features (``position_scale`` 1, the layout is the features' names, then
lambda), its ``[-1, 1]`` output (tanh) is mapped onto the task's action box, and ``action_dim``
is the box's. :meth:`Policy.act` then takes the features in place of positions.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.architectures import (
    ARCHITECTURES,
    KIND_ARCHITECTURES,
    KINDS,
    expected_shapes,
)
from acrl_policy.features import (
    position_tiles,
    sample_directions,
    sigmoid,
    softmax,
    tile_count,
    tile_indices,
)

FORMAT = "acrl-policy"
VERSION = 1
ACTIVATIONS = {"relu": lambda x: np.maximum(x, 0.0), "tanh": np.tanh}
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
#: the most tile indicators a policy file may ask for (its input is dense)
MAX_TILES = 100_000


class PolicyFileError(ValueError):
    """A policy file that cannot be used; the message names the file and what is wrong."""


def observation_layout(
    region_names: list[str], expert: bool, features: list[str] | None = None
) -> list[str]:
    """The network input's names: the position (or a task's ``features``), then lambda."""
    head = ["x", "y"] if features is None else list(features)
    return head + ([f"lambda:{n}" for n in region_names] if expert else [])


@dataclass
class Policy:
    """A loaded (or freshly built) policy: metadata plus numpy weights."""

    metadata: dict[str, Any]
    weights: dict[str, np.ndarray]
    path: str = "<memory>"
    _layers: list[tuple[np.ndarray, np.ndarray]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        arch = self.metadata["architecture"]
        w = self.weights
        self.position_scale = float(self.metadata["observation"]["position_scale"])
        self.lambda_scale = float(self.metadata["observation"]["lambda_scale"])
        self._recurrent = arch["type"] in KIND_ARCHITECTURES["recurrent"]
        self._gaussian_gru = arch["type"] == "gaussian_gru"
        self._integrator = arch["type"] == "integrator_mlp"
        box = self.metadata.get("task_api")
        self._box = (
            None
            if box is None
            else (np.asarray(box["action_low"], float), np.asarray(box["action_high"], float))
        )
        self._categorical = arch["type"] in (
            "categorical_direction_mlp",
            "categorical_direction_gru",
        )
        if self._integrator:
            self._memory = (
                np.ascontiguousarray(w["memory.weight_hh"].T),
                np.ascontiguousarray(w["memory.weight_ih"].T),
                w["memory.bias"],
            )
            self.hidden_size = int(arch["memory_size"]) + 1  # the units and the started flag
            self._centers = None
        elif self._recurrent:
            # x @ W_ih.T and h @ W_hh.T, gates (r, z, n) in columns [0:H], [H:2H], [2H:3H]
            self._gru_ih = (np.ascontiguousarray(w["gru.weight_ih"].T), w["gru.bias_ih"])
            self._gru_hh = (np.ascontiguousarray(w["gru.weight_hh"].T), w["gru.bias_hh"])
            head = "mu" if self._gaussian_gru else "logits"
            self._mu = (np.ascontiguousarray(w[f"{head}.weight"].T), w[f"{head}.bias"])
            # optional head layer: tanh(W [h_t, x_t] + b) before the logits
            self._gru_head = (
                (np.ascontiguousarray(w["head.weight"].T), w["head.bias"])
                if arch.get("head_hidden")
                else None
            )
            self.hidden_size = int(arch["hidden_size"])
            ri = arch.get("region_inputs")
            self._centers = None if ri is None else np.asarray(ri["centers"], dtype=np.float64)
            self._radii = None if ri is None else np.asarray(ri["radii"], dtype=np.float64)
            return
        tiles = arch.get("position_tiles")
        self._tiles = None if tiles is None else (int(tiles["tilings"]), int(tiles["cells"]))
        n = len(arch["hidden"])
        # transposed once, so a forward pass is h @ W + b
        self._layers = [
            (np.ascontiguousarray(w[f"hidden.{k}.weight"].T), w[f"hidden.{k}.bias"])
            for k in range(n)
        ]
        self._act = ACTIVATIONS[arch["activation"]]
        self._squashed = arch["type"] == "squashed_gaussian_mlp"
        head = "logits" if self._categorical else "mu"
        self._mu = (np.ascontiguousarray(w[f"{head}.weight"].T), w[f"{head}.bias"])
        if self._squashed:
            self._log_std = (np.ascontiguousarray(w["log_std.weight"].T), w["log_std.bias"])

    @property
    def kind(self) -> str:
        return self.metadata["kind"]

    @property
    def sha256(self) -> str:
        """The sha256 of the weights file ('' for a policy not saved yet)."""
        return str(self.metadata.get("weights", {}).get("sha256", ""))

    @property
    def is_expert(self) -> bool:
        return self.kind == "expert"

    @property
    def is_recurrent(self) -> bool:
        """A policy with memory: :meth:`act` needs the runs' ``memory``."""
        return self._recurrent

    @property
    def regions(self) -> list[str]:
        return list(self.metadata["regions"])

    def initial_memory(self, n: int) -> np.ndarray:
        """The memory of ``n`` runs at their step 0: ``(n, H)`` zeros (``(n, 0)`` when the
        policy is memoryless)."""
        return np.zeros((n, self.hidden_size if self._recurrent else 0))

    def gru_step(self, obs: np.ndarray, h: np.ndarray) -> np.ndarray:
        """One GRU step (torch's ``nn.GRUCell`` equations) from hidden ``h (N, H)``."""
        hs = self.hidden_size
        gi = obs @ self._gru_ih[0] + self._gru_ih[1]
        gh = h @ self._gru_hh[0] + self._gru_hh[1]
        r = sigmoid(gi[:, :hs] + gh[:, :hs])
        z = sigmoid(gi[:, hs : 2 * hs] + gh[:, hs : 2 * hs])
        n = np.tanh(gi[:, 2 * hs :] + r * gh[:, 2 * hs :])
        return (1.0 - z) * n + z * h

    def integrator_step(self, obs: np.ndarray, memory: np.ndarray) -> np.ndarray:
        """The integrator units' next memory ``(N, M + 1)`` from the input of this step: the
        units stay 0 at a run's step 0 (flag 0), then ``max(0, U m + W x + b)``."""
        u, w, b = self._memory
        units, started = memory[:, :-1], memory[:, -1:]
        new = np.where(started > 0, np.maximum(units @ u + obs @ w + b, 0.0), 0.0)
        return np.concatenate([new, np.ones_like(started)], axis=-1)

    def memory_logits(self, obs: np.ndarray, h: np.ndarray) -> np.ndarray:
        """A recurrent policy's ``(N, K)`` bin logits from the input and the memory of the
        same step (the memory already advanced by that input)."""
        feat = h
        if self._gru_head is not None:
            w, b = self._gru_head
            feat = np.tanh(np.concatenate([h, obs], axis=-1) @ w + b)
        return feat @ self._mu[0] + self._mu[1]

    def observe(
        self, states: np.ndarray, lambdas: np.ndarray | None = None, dense_tiles: bool = True
    ) -> np.ndarray:
        """The network input for positions ``(N, 2)`` and, for an expert, lambda ``(N, m)``
        (``dense_tiles`` false: a tile policy's scaled position alone, which it reads its tiles
        from)."""
        s = np.asarray(states, dtype=np.float64)
        obs = s / self.position_scale
        if self._recurrent and self._centers is not None:
            dist = np.linalg.norm(s[..., None, :] - self._centers, axis=-1)
            inside = (dist**2 <= self._radii**2).astype(np.float64)  # as World.constraint_rewards
            edge = np.clip((dist - self._radii) / self._radii, -1.0, 1.0)
            obs = np.concatenate([obs, inside, edge], axis=-1)
        if not self._recurrent and self._tiles is not None and dense_tiles:
            obs = position_tiles(obs, *self._tiles)
        if self.is_expert:
            if lambdas is None:
                raise ValueError(f"{self.path}: an expert policy needs lambda")
            obs = np.concatenate([obs, np.asarray(lambdas) / self.lambda_scale], axis=-1)
        return obs

    def _head(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = np.asarray(obs, dtype=np.float64)
        layers = self._layers
        if self._tiles is not None and h.shape[-1] == 2:
            # the scaled position of a tile policy: the first product with its tiles is a sum
            # of T rows (the same as with the dense indicators of observe())
            w, b = layers[0] if layers else self._mu
            h = w[tile_indices(h, *self._tiles)].sum(axis=1) + b
            if not layers:
                return h, h
            h, layers = self._act(h), layers[1:]
        for w, b in layers:
            h = self._act(h @ w + b)
        return h, h @ self._mu[0] + self._mu[1]

    def direction_probabilities(self, obs: np.ndarray) -> np.ndarray:
        """``(N, K)`` bin probabilities of a ``categorical_direction_mlp``."""
        if not self._categorical or self._recurrent:
            raise ValueError(f"{self.path}: not a memoryless categorical direction policy")
        return softmax(self._head(obs)[1])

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
            return sample_directions(self.direction_probabilities(obs), rng, deterministic)
        mu, log_std = self.distribution(obs)
        a = mu if deterministic else mu + np.exp(log_std) * rng.standard_normal(mu.shape)
        return np.tanh(a) if self._squashed else a

    def act(
        self,
        states: np.ndarray,
        lambdas: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        deterministic: bool = False,
        memory: np.ndarray | None = None,
    ) -> np.ndarray:
        """Unit-length directions for a batch of positions (and lambda, for an expert). A
        recurrent policy takes its runs' ``memory`` (:meth:`initial_memory`) and advances it in
        place by this step, so call it exactly once per step of each run."""
        obs = self.observe(states, lambdas, dense_tiles=False)
        if self._recurrent and (memory is None or memory.shape != (len(obs), self.hidden_size)):
            raise ValueError(
                f"{self.path}: a recurrent policy needs memory of shape "
                f"({len(obs)}, {self.hidden_size}) (initial_memory)"
            )
        if self._integrator:
            memory[...] = self.integrator_step(obs, memory)
            a = np.tanh(self._head(np.concatenate([obs, memory[:, :-1]], axis=-1))[1])
        elif self._recurrent:
            memory[...] = self.gru_step(obs, memory)
            if self._gaussian_gru:  # the fitted mean action, squashed into the box
                a = np.tanh(self.memory_logits(obs, memory))
            else:
                a = sample_directions(softmax(self.memory_logits(obs, memory)), rng, deterministic)
        else:
            a = self.raw_action(obs, rng, deterministic)
        if self._box is not None:  # a task policy: [-1, 1] onto the task's action box
            low, high = self._box
            return np.clip(low + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (high - low), low, high)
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
    """Metadata for a new policy of ``kind`` (one of :data:`KINDS`)."""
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


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _atomic_write(path: Path, write) -> None:
    """Write ``path`` through a temporary file and a rename, with the mode a plain ``open``
    would give it (``mkstemp`` makes 0600)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.chmod(tmp, 0o666 & ~_umask())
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


def _read_arrays(npz: Path, blob: bytes) -> dict[str, np.ndarray]:
    """The float arrays of the ``.npz`` bytes ``blob`` (read from ``npz``: the very bytes whose
    sha256 was checked, not a second read of the file), never unpickling; anything else is a
    one-line error."""
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise PolicyFileError(f"weights {npz.name} are not an .npz archive")
            out = {}
            for k in data.files:
                v = data[k]
                if not isinstance(v, np.ndarray) or v.dtype.kind not in "fiu":
                    raise PolicyFileError(
                        f"weights {npz.name}: member {k!r} is not a numeric array"
                    )
                out[k] = v.astype(np.float64)
            return out
    except PolicyFileError:
        raise
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise PolicyFileError(
            f"weights {npz.name}: unreadable without unpickling ({exc})"
        ) from None


def _geometry(world: dict[str, Any]) -> dict[str, Any]:
    """What of a task's ``world`` a policy depends on: the square, the step, the discs."""
    return {
        "size": float(world["size"]),
        "step_length": float(world["step_length"]),
        "regions": [
            (r["name"], [float(c) for c in r["center"]], float(r["radius"]))
            for r in world["regions"]
        ],
    }


def _weights_path(p: Path, name: Any) -> Path:
    """The weights file named in ``p``'s metadata, beside ``p``; a renamed pair (``NEW.json``,
    ``NEW.npz``) loads too: the sha256 check decides whether it is the right file."""
    if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
        raise PolicyFileError(f"weights file {name!r} must be a file name beside the JSON")
    named = p.parent / name
    pair = p.with_suffix(".npz")
    return named if named.exists() or not pair.exists() else pair


def load_policy(
    path: str | os.PathLike, num_regions: int | None = None, task: Any = None
) -> Policy:
    """Load and validate a policy file; ``num_regions`` checks it fits the task's regions;
    ``task`` (a ``TaskConfig``) checks that and, for a file that stores the task it was made
    for, the same square, step length and discs (the requirements may differ)."""
    p = Path(path)
    if task is not None:
        num_regions = task.num_regions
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
        if kind not in KINDS:
            raise PolicyFileError(f"kind {kind!r} is not one of {', '.join(KINDS)}")
        if arch.get("type") not in ARCHITECTURES or arch.get("activation") not in ACTIVATIONS:
            raise PolicyFileError(
                f"unknown architecture {arch.get('type')}/{arch.get('activation')}"
            )
        if arch["type"] not in KIND_ARCHITECTURES[kind]:
            raise PolicyFileError(f"a {kind} policy cannot have architecture {arch['type']}")
        task_api = meta.get("task_api")
        features = None if task_api is None else list(task_api["features"])
        action_dim = 2 if task_api is None else len(task_api["action_low"])
        if task_api is not None:
            low = np.asarray(task_api["action_low"], dtype=float)
            high = np.asarray(task_api["action_high"], dtype=float)
            if low.shape != high.shape or not (np.isfinite(low).all() and (high > low).all()):
                raise PolicyFileError("task_api action_low/action_high: not a finite box")
        if obs["layout"] != observation_layout(regions, kind == "expert", features):
            raise PolicyFileError(f"observation layout {obs['layout']} does not match {kind}")
        inputs = len(obs["layout"])
        if arch.get("region_inputs") is not None:
            ri = arch["region_inputs"]
            if np.shape(ri["centers"]) != (len(regions), 2) or np.shape(ri["radii"]) != (
                len(regions),
            ):
                raise PolicyFileError(f"region_inputs do not have one disc per region {regions}")
            if not (np.asarray(ri["radii"], dtype=float) > 0).all():
                raise PolicyFileError("region_inputs radii must be > 0")
            inputs += 2 * len(regions)
        if arch.get("position_tiles") is not None:
            tiles = arch["position_tiles"]
            if arch["type"] != "categorical_direction_mlp" or kind != "distilled":
                raise PolicyFileError("position_tiles need a distilled categorical_direction_mlp")
            sizes = (tiles.get("tilings"), tiles.get("cells"))
            if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in sizes):
                raise PolicyFileError(f"position_tiles {tiles}: tilings and cells must be ints > 0")
            if tile_count(tiles) > MAX_TILES:
                raise PolicyFileError(f"position_tiles {tiles}: more than {MAX_TILES} tiles")
            inputs = tile_count(tiles)  # the tiles replace the position
        if arch["obs_dim"] != inputs or arch["action_dim"] != action_dim:
            raise PolicyFileError("architecture obs_dim/action_dim do not match the layout")
        if num_regions is not None and len(regions) != num_regions:
            raise PolicyFileError(
                f"policy is for {len(regions)} region(s) {regions}, the task has {num_regions}"
            )
        if task_api is None and task is not None and isinstance(meta.get("task"), dict):
            made, given = _geometry(meta["task"]["world"]), _geometry(task.to_dict()["world"])
            diff = [k for k in made if made[k] != given[k]]
            if diff:
                raise PolicyFileError(
                    f"made for another task: its {', '.join(diff)} "
                    f"{', '.join(str(made[k]) for k in diff)} differ from the task's "
                    f"{', '.join(str(given[k]) for k in diff)}"
                )
        npz = _weights_path(p, meta["weights"]["file"])
        try:
            blob = npz.read_bytes()
        except OSError as exc:
            raise PolicyFileError(f"cannot read weights {npz.name} ({exc.strerror})") from None
        if hashlib.sha256(blob).hexdigest() != meta["weights"]["sha256"]:
            raise PolicyFileError(f"weights {npz.name} do not match their sha256 (truncated?)")
        weights = _read_arrays(npz, blob)
        expected = expected_shapes(arch)
        got = {k: tuple(v.shape) for k, v in weights.items()}
        if got != expected:
            raise PolicyFileError(f"weights {sorted(got.items())} do not match the architecture")
        bad = sorted(k for k, v in weights.items() if not np.isfinite(v).all())
        if bad:
            raise PolicyFileError(f"weights {npz.name}: non-finite values in {', '.join(bad)}")
    except PolicyFileError as exc:
        raise PolicyFileError(f"{p}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyFileError(f"{p}: malformed metadata or weights ({exc!r})") from None
    return Policy(meta, weights, str(p))
