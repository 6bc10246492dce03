"""What the policy file's architectures compute with, apart from their layers: the tile coding
of a position (``position_tiles``, for the categorical learner and the GAIL discriminator) and
the sampling of a direction from bin probabilities. No ROS; numpy only."""

from __future__ import annotations

from typing import Any

import numpy as np


def tile_count(tiles: dict[str, Any]) -> int:
    """The number of tile indicators of a ``position_tiles`` setting: T (C + 1)^2."""
    return int(tiles["tilings"]) * (int(tiles["cells"]) + 1) ** 2


def tile_indices(scaled: np.ndarray, tilings: int, cells: int) -> np.ndarray:
    """The active tile of every grid for positions scaled to ``[0, 1]^2`` (``(N, 2)``):
    ``(N, T)`` indices into the ``T (C + 1)^2`` tiles. Grid j is shifted by
    ``(j / T, 3 j / T) mod 1`` of a cell (asymmetric offsets, Sutton & Barto 9.5.4), so each grid
    needs C + 1 cells a side."""
    u = np.asarray(scaled, dtype=np.float64)[:, :2] * cells
    side = cells + 1
    j = np.arange(tilings)
    offsets = np.stack([np.mod(j / tilings, 1.0), np.mod(3 * j / tilings, 1.0)], axis=-1)
    idx = np.clip(np.floor(u[:, None, :] + offsets), 0, cells).astype(np.int64)  # (N, T, 2)
    return j * side * side + idx[..., 0] * side + idx[..., 1]


def position_tiles(scaled: np.ndarray, tilings: int, cells: int) -> np.ndarray:
    """The tile coding of positions scaled to ``[0, 1]^2``: ``(N, T (C + 1)^2)`` indicators,
    one per grid set (:func:`tile_indices`)."""
    flat = tile_indices(scaled, tilings, cells)
    out = np.zeros((len(flat), tile_count({"tilings": tilings, "cells": cells})))
    np.put_along_axis(out, flat, 1.0, axis=1)
    return out


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def sample_directions(
    p: np.ndarray, rng: np.random.Generator | None, deterministic: bool
) -> np.ndarray:
    """Unit directions from bin probabilities ``(N, K)``: bin k with probability p_k, the angle
    uniform within it (``deterministic``: the most likely bin's centre)."""
    k_dirs = p.shape[-1]
    if deterministic:
        theta = (p.argmax(axis=-1) + 0.5) * (2 * np.pi / k_dirs)
    else:
        u = rng.random(p.shape[:-1] + (1,))
        k = np.minimum((u > p.cumsum(axis=-1)).sum(axis=-1), k_dirs - 1)
        theta = (k + rng.random(k.shape)) * (2 * np.pi / k_dirs)
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def softmax(logits: np.ndarray) -> np.ndarray:
    p = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return p / p.sum(axis=-1, keepdims=True)
