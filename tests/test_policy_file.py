"""The policy file: round trip, no pickle, and one-line errors for bad files."""

import json

import numpy as np
import pytest

from acrl_policy.policy_file import PolicyFileError, load_policy, random_policy, save_policy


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
    with pytest.raises(PolicyFileError, match="malformed"):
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
