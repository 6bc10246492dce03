"""The policy file: round trip, no pickle, and one-line errors for bad files."""

import json

import numpy as np
import pytest

from acrl_policy.policy_file import PolicyFileError, load_policy, save_policy
from acrl_policy.untrained import random_policy


def test_round_trip_gives_the_same_actions(tmp_path):
    pol = random_policy(["red", "blue"], expert=True, seed=3)
    path = save_policy(pol, tmp_path / "p.json")
    back = load_policy(path, num_regions=2)
    assert back.is_expert and back.regions == ["red", "blue"]
    s = np.array([[1.0, 2.0], [7.0, 3.0]])
    lam = np.array([[0.0, 5.0], [3.0, 1.0]])
    a1 = pol.act(s, lam, np.random.default_rng(0))
    a2 = back.act(s, lam, np.random.default_rng(0))
    np.testing.assert_allclose(a1, a2, atol=1e-5)  # stored as float32
    np.testing.assert_allclose(np.linalg.norm(a2, axis=1), 1.0)
    meta = json.loads(path.read_text())
    assert meta["observation"]["layout"] == ["x", "y", "lambda:red", "lambda:blue"]


def test_distilled_policy_needs_no_lambda(tmp_path):
    pol = load_policy(save_policy(random_policy(["r", "b"], expert=False), tmp_path / "d.json"))
    assert pol.kind == "distilled"
    a = pol.act(np.array([[5.0, 5.0]]), None, deterministic=True)
    assert a.shape == (1, 2)


def test_region_count_mismatch_names_the_file(tmp_path):
    path = save_policy(random_policy(["a", "b", "c"]), tmp_path / "three.json")
    with pytest.raises(PolicyFileError, match=r"three\.json: policy is for 3 region"):
        load_policy(path, num_regions=2)


def test_truncated_weights_are_detected(tmp_path):
    path = save_policy(random_policy(["a", "b"]), tmp_path / "p.json")
    npz = tmp_path / "p.npz"
    npz.write_bytes(npz.read_bytes()[:100])
    with pytest.raises(PolicyFileError, match="sha256"):
        load_policy(path)


def test_pickled_weights_are_refused(tmp_path):
    path = save_policy(random_policy(["a", "b"]), tmp_path / "p.json")
    npz = tmp_path / "p.npz"
    np.savez(npz, **{"hidden.0.weight": np.array([object()], dtype=object)})
    meta = json.loads(path.read_text())
    import hashlib

    meta["weights"]["sha256"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    path.write_text(json.dumps(meta))
    with pytest.raises(PolicyFileError, match="unreadable without unpickling"):
        load_policy(path)


@pytest.mark.parametrize(
    "text, message",
    [
        ("not json", "not a policy JSON"),
        ('{"format": "other"}', "format is not"),
        ('{"format": "acrl-policy", "version": 1}', "malformed"),
    ],
)
def test_malformed_metadata(tmp_path, text, message):
    p = tmp_path / "bad.json"
    p.write_text(text)
    with pytest.raises(PolicyFileError, match=message):
        load_policy(p)
    with pytest.raises(PolicyFileError, match="cannot read"):
        load_policy(tmp_path / "missing.json")


def test_categorical_direction_policy_round_trips_and_samples_its_bins(tmp_path):
    from acrl_policy.policy_file import Policy, load_policy, make_metadata, save_policy

    k = 8
    rng = np.random.default_rng(0)
    weights = {
        "hidden.0.weight": rng.normal(size=(16, 2)),
        "hidden.0.bias": rng.normal(size=16),
        "logits.weight": np.zeros((k, 16)),
        "logits.bias": np.log(np.array([0.7, 0.3, 0, 0, 0, 0, 0, 0]) + 1e-12),
    }
    arch = {
        "type": "categorical_direction_mlp",
        "activation": "tanh",
        "hidden": [16],
        "obs_dim": 2,
        "action_dim": 2,
        "directions": k,
    }
    meta = make_metadata("distilled", ["red", "blue"], arch, 10.0, 10.0)
    path = save_policy(Policy(meta, weights), tmp_path / "cat.json")
    pol = load_policy(path, 2)
    a = pol.act(np.full((20000, 2), 5.0), None, np.random.default_rng(1))
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0)
    theta = np.mod(np.arctan2(a[:, 1], a[:, 0]), 2 * np.pi)
    bins = (theta / (2 * np.pi / k)).astype(int)
    assert set(bins.tolist()) == {0, 1}
    assert abs((bins == 0).mean() - 0.7) < 0.02
    # uniform within the bin: the angle is not quantised
    assert len(np.unique(np.round(theta, 6))) > 10000
    det = pol.act(np.full((3, 2), 5.0), None, None, deterministic=True)
    np.testing.assert_allclose(det, [[np.cos(np.pi / 8), np.sin(np.pi / 8)]] * 3)


def test_non_finite_weights_are_refused_even_with_a_matching_sha256(tmp_path):
    import hashlib

    pol = random_policy(["a", "b"], seed=4)
    pol.weights["mu.bias"] = np.array([np.nan, 0.0])
    path = save_policy(pol, tmp_path / "nan.json")  # save_policy records the sha256 of the NaNs
    meta = json.loads(path.read_text())
    assert (
        meta["weights"]["sha256"] == hashlib.sha256((tmp_path / "nan.npz").read_bytes()).hexdigest()
    )
    with pytest.raises(
        PolicyFileError, match=r"nan\.json: weights nan\.npz: non-finite values in mu\.bias"
    ):
        load_policy(path)


def with_weights(path, blob: bytes):
    """Replace ``path``'s weights by ``blob``, with a matching sha256 (an attacker's file)."""
    import hashlib

    npz = path.with_suffix(".npz")
    npz.write_bytes(blob)
    meta = json.loads(path.read_text())
    meta["weights"]["sha256"] = hashlib.sha256(blob).hexdigest()
    path.write_text(json.dumps(meta))
    return path


def pickled_zip() -> bytes:
    """A ``torch.save`` file: a zip whose members are a pickle and raw storages."""
    import io

    import torch

    buf = io.BytesIO()
    torch.save({"hidden.0.weight": torch.zeros(2, 2)}, buf)
    return buf.getvalue()


def npy_member_with_pickle_body() -> bytes:
    import io
    import pickle
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("hidden.0.weight.npy", pickle.dumps({"x": 1}))
    return buf.getvalue()


@pytest.mark.parametrize("blob", [pickled_zip, npy_member_with_pickle_body])
def test_finding_7_zip_weights_with_pickle_members_are_a_one_line_error(tmp_path, blob):
    path = with_weights(save_policy(random_policy(["a", "b"]), tmp_path / "p.json"), blob())
    with pytest.raises(PolicyFileError, match=r"p\.json: weights p\.npz: ") as exc:
        load_policy(path)
    assert "\n" not in str(exc.value)


def test_finding_8_a_renamed_pair_loads_and_weights_stay_beside_the_json(tmp_path):
    import shutil

    pol = random_policy(["a", "b"], seed=2)
    path = save_policy(pol, tmp_path / "expert.json")
    shutil.copy(path, tmp_path / "copy.json")
    shutil.copy(path.with_suffix(".npz"), tmp_path / "copy.npz")
    path.with_suffix(".npz").unlink()  # the original pair is gone: only the renamed one
    loaded = load_policy(tmp_path / "copy.json")
    assert all(np.array_equal(loaded.weights[k], np.float32(v)) for k, v in pol.weights.items())
    (tmp_path / "sub").mkdir()
    for ref in ("../expert.npz", "/etc/passwd", "sub/copy.npz", ".."):
        meta = json.loads((tmp_path / "copy.json").read_text())
        meta["weights"]["file"] = ref
        (tmp_path / "sub" / "p.json").write_text(json.dumps(meta))
        with pytest.raises(PolicyFileError, match="must be a file name beside the JSON"):
            load_policy(tmp_path / "sub" / "p.json")


def test_finding_9_a_moved_disc_is_refused(tmp_path):
    import dataclasses

    from acrl_sim.world import Region, TaskConfig

    task = TaskConfig()
    pol = random_policy(task.region_names)
    pol = type(pol)({**pol.metadata, "task": task.to_dict()}, pol.weights)
    path = save_policy(pol, tmp_path / "p.json")
    assert load_policy(path, task=task).kind == "expert"
    other_c = dataclasses.replace(
        task, regions=tuple(dataclasses.replace(r, requirement=0.3) for r in task.regions)
    )
    load_policy(path, task=other_c)  # other requirements: the same geometry, accepted
    red, blue = task.regions
    moved = dataclasses.replace(task, regions=(Region("red", (3.0, 7.5), 2.0, 0.4), blue))
    with pytest.raises(PolicyFileError, match=r"p\.json: made for another task: its regions"):
        load_policy(path, task=moved)
    with pytest.raises(PolicyFileError, match="its size"):
        load_policy(path, task=dataclasses.replace(task, size=12.0))


def test_finding_10_policy_files_get_the_umask_default_mode(tmp_path):
    import os

    old = os.umask(0o022)
    try:
        path = save_policy(random_policy(["a", "b"]), tmp_path / "p.json")
    finally:
        os.umask(old)
    assert (path.stat().st_mode & 0o777, path.with_suffix(".npz").stat().st_mode & 0o777) == (
        0o644,
        0o644,
    )


def test_tile_coded_policy_round_trips_and_its_tiles_are_one_per_grid(tmp_path):
    from acrl_policy.features import position_tiles
    from acrl_policy.policy_file import Policy, make_metadata

    # every grid has exactly one active tile, and a grid's shift moves the tile boundaries
    u = np.random.default_rng(0).uniform(0, 1, (500, 2))
    u[:4] = [[0, 0], [1, 1], [0, 1], [0.5, 0.5]]  # corners and walls are inside the grids
    tiles = position_tiles(u, 4, 5)
    assert tiles.shape == (500, 4 * 36)
    np.testing.assert_array_equal(tiles.reshape(500, 4, 36).sum(axis=2), 1.0)
    a, b = position_tiles(np.array([[0.19, 0.5], [0.21, 0.5]]), 1, 5)
    assert (a != b).any()  # x = 0.2 is a cell boundary of grid 0 (5 cells)
    a, b = position_tiles(np.array([[0.19, 0.5], [0.21, 0.5]]), 2, 5)[:, 36:]
    assert (a == b).all()  # grid 1 is shifted by half a cell in x: no boundary at 0.2

    k, arch = 4, {"tilings": 2, "cells": 5}
    rng = np.random.default_rng(1)
    weights = {"logits.weight": rng.normal(size=(k, 72)), "logits.bias": rng.normal(size=k)}
    meta = make_metadata(
        "distilled",
        ["red", "blue"],
        {
            "type": "categorical_direction_mlp",
            "activation": "tanh",
            "hidden": [],
            "obs_dim": 72,
            "action_dim": 2,
            "directions": k,
            "position_tiles": arch,
        },
        10.0,
        10.0,
    )
    path = save_policy(Policy(meta, weights), tmp_path / "tiles.json")
    pol = load_policy(path, 2)
    s = rng.uniform(0, 10, (300, 2))
    logits = position_tiles(s / 10.0, 2, 5) @ weights["logits.weight"].T + weights["logits.bias"]
    expect = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    # the dense tiles and the position alone (a sum of weight columns) give the same
    np.testing.assert_allclose(pol.direction_probabilities(pol.observe(s)), expect, atol=1e-6)
    np.testing.assert_allclose(pol.direction_probabilities(s / 10.0), expect, atol=1e-6)
    # a tile setting that does not match the weights, or is not whole, is one line
    for bad, message in (
        ({"tilings": 3, "cells": 5}, "do not match"),
        ({"tilings": 2, "cells": 0}, "ints > 0"),
        ({"tilings": 2.5, "cells": 5}, "ints > 0"),
        ({"tilings": 1000, "cells": 99}, "more than"),
    ):
        m = json.loads(path.read_text())
        m["architecture"]["position_tiles"] = bad
        if message == "do not match":
            m["architecture"]["obs_dim"] = bad["tilings"] * 36
        path.write_text(json.dumps(m))
        with pytest.raises(PolicyFileError, match=message):
            load_policy(path, 2)


def test_the_weights_parsed_are_the_bytes_hashed(tmp_path, monkeypatch):
    """Weights swapped on disk between the sha256 check and the parse are not what loads: the
    file is read once, and those bytes are both hashed and parsed."""
    import pathlib

    path = save_policy(random_policy(["red", "blue"], seed=1), tmp_path / "p.json")
    npz = tmp_path / "p.npz"
    other = save_policy(random_policy(["red", "blue"], seed=2), tmp_path / "q.json")
    swap = (tmp_path / "q.npz").read_bytes()
    real = pathlib.Path.read_bytes

    def read_then_swap(self):
        data = real(self)
        if self == npz:
            npz.write_bytes(swap)  # the attacker's swap, right after the read
        return data

    monkeypatch.setattr(pathlib.Path, "read_bytes", read_then_swap)
    got = load_policy(path)
    monkeypatch.undo()
    want = load_policy(other).weights  # the swapped-in weights differ from the hashed ones
    assert any(not np.array_equal(got.weights[k], want[k]) for k in got.weights)
    npz.write_bytes(swap)
    with pytest.raises(PolicyFileError, match="sha256"):  # the next load sees the swap
        load_policy(path)
