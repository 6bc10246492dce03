"""World dynamics, rewards and task config against hand-computed values."""

import numpy as np
import pytest

from acrl_sim.world import ConfigError, TaskConfig, World, load_task_config, task_config_from_dict


def test_thesis_defaults_from_the_installed_config():
    task = load_task_config(None)
    assert task.size == 10.0 and task.step_length == 0.5 and task.objective_reward == 0.0
    assert task.centers.tolist() == [[2.5, 7.5], [7.5, 2.5]]
    assert task.radii.tolist() == [2.0, 2.0] and task.requirements.tolist() == [0.4, 0.4]
    assert (task.dual.eta, task.dual.epoch) == (0.1, 1)
    assert task.augmentation.episode_steps == 40
    assert task.to_dict() == TaskConfig().to_dict()


def test_step_moves_half_a_unit_along_the_direction():
    w = World()
    s = np.array([[5.0, 5.0], [1.0, 2.0], [3.0, 3.0]])
    a = np.array([[3.0, 4.0], [0.0, -1.0], [-1.0, -1.0]])  # lengths 5, 1, sqrt(2)
    expected = np.array([[5.3, 5.4], [1.0, 1.5], [3.0 - 0.5 / np.sqrt(2)] * 2])
    np.testing.assert_allclose(w.step(s, a), expected, atol=1e-12)


def test_step_clips_to_the_square_and_zero_action_stays():
    w = World()
    s = np.array([[9.9, 0.2], [4.0, 4.0]])  # +x and -y would leave the square
    a = np.array([[1.0, -1.0], [0.0, 0.0]])
    out = w.step(s, a)
    np.testing.assert_allclose(out[0], [10.0, 0.0], atol=1e-12)  # both coordinates clipped
    assert out[1].tolist() == [4.0, 4.0]
    np.testing.assert_allclose(w.step([[0.1, 9.8]], [[-1.0, 1.0]]), [[0.0, 10.0]])


def test_constraint_rewards_inside_on_and_outside_the_discs():
    w = World()
    s = np.array([[2.5, 7.5], [4.5, 7.5], [4.51, 7.5], [7.5, 2.5], [5.0, 5.0], [0.0, 0.0]])
    r = w.constraint_rewards(s)
    assert r.tolist() == [[1, 0], [1, 0], [0, 0], [0, 1], [0, 0], [0, 0]]


def test_lagrangian_reward_is_eq_2_6():
    w = World()
    r = np.array([[1.0, 0.0], [0.0, 0.0]])
    lam = np.array([[7.0, 2.0], [1.0, 1.0]])
    # 0 + 7 (1 - 0.4) + 2 (0 - 0.4) = 3.4 ; 1 (-0.4) + 1 (-0.4) = -0.8
    np.testing.assert_allclose(w.lagrangian_rewards(r, lam), [3.4, -0.8])


def test_three_regions_from_a_config_file(tmp_path):
    cfg = tmp_path / "three.yaml"
    cfg.write_text(
        "world:\n  objective_reward: 0.5\n  regions:\n"
        "    - {name: a, center: [2, 2], radius: 1, requirement: 0.2}\n"
        "    - {name: b, center: [8, 2], radius: 1.5, requirement: 0.3}\n"
        "    - {name: c, center: [5, 8], radius: 1, requirement: 0.1}\n"
    )
    task = load_task_config(cfg)
    w = World(task)
    assert task.num_regions == 3 and task.region_names == ["a", "b", "c"]
    r = w.constraint_rewards([[2.0, 2.9], [9.4, 2.0], [5.0, 8.0], [5.0, 5.0]])
    assert r.tolist() == [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]]
    # r0 + 1 (1 - .2) + 2 (0 - .3) + 3 (0 - .1) = 0.5 + 0.8 - 0.6 - 0.3
    np.testing.assert_allclose(w.lagrangian_rewards(r[0], [1.0, 2.0, 3.0]), 0.4)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"world": {"sise": 10}}, "unknown key(s) sise"),
        ({"dual": {"eta": "fast"}}, "dual.eta: expected float"),
        ({"dual": {"epoch": 1.5}}, "dual.epoch: expected int"),
        ({"world": {"regions": []}}, "non-empty list"),
        ({"world": {"regions": [{"center": [1, 1], "radius": 1}]}}, "missing key requirement"),
        ({"augmentation": {"episode_steps": 0}}, "must be > 0"),
    ],
)
def test_bad_config_gives_a_clear_error(data, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        task_config_from_dict(data, "bad.yaml")


def test_unreadable_config_names_the_file(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml"):
        load_task_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("world: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_task_config(bad)
