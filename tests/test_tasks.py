"""The task API's contract on every built-in task and the example, the thesis task against
World, diff_drive's kinematics by hand, the registry's errors, and the gymnasium adapter."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from pendulum_budget import PendulumBudgetTask  # examples/, on pytest's pythonpath

from acrl_sim.tasks.api import Task, TaskError
from acrl_sim.tasks.diff_drive import DiffDriveTask
from acrl_sim.tasks.gym_adapter import GymTask
from acrl_sim.tasks.regions import RegionsTask
from acrl_sim.tasks.registry import load_task, task_class
from acrl_sim.world import World, load_task_config

ROOT = Path(__file__).resolve().parent.parent

TASKS = [RegionsTask(), DiffDriveTask(), PendulumBudgetTask()]


@pytest.mark.parametrize("task", TASKS, ids=lambda t: t.name)
def test_contract_spaces_batched_steps_rewards_and_seeded_resets(task: Task):
    rng = np.random.default_rng(3)
    n = 64
    s = task.reset(np.random.default_rng(1), n)
    assert s.shape == (n, task.state_dim) and np.isfinite(s).all()
    np.testing.assert_array_equal(s, task.reset(np.random.default_rng(1), n))  # seeded
    assert not np.array_equal(s, task.reset(np.random.default_rng(2), n))
    a = rng.uniform(task.action_low, task.action_high, (n, task.action_dim))
    assert task.action_space.contains(a[0].astype(np.float32))
    s2 = task.step(s, a)
    assert s2.shape == s.shape and np.isfinite(s2).all()
    for i in range(0, n, 9):  # the batch equals one agent at a time
        np.testing.assert_allclose(task.step(s[i : i + 1], a[i : i + 1])[0], s2[i], atol=1e-12)
    r = task.constraint_rewards(s, a, s2)
    r0 = task.objective_reward(s, a, s2)
    assert r.shape == (n, task.num_constraints) and r0.shape == (n,)
    assert np.isfinite(r).all() and np.isfinite(r0).all()
    f = task.features(s)
    assert f.shape == (n, len(task.feature_names)) and np.isfinite(f).all()
    assert len(task.requirements) == task.num_constraints
    # every task's config round-trips through its own from_config
    again = type(task).from_config(task.to_dict())
    assert again.to_dict() == task.to_dict()


def test_rewards_in_their_ranges():
    rng = np.random.default_rng(0)
    for task, lo, hi in ((DiffDriveTask(), -1.0, 1.0), (PendulumBudgetTask(), -1.0, 1.0)):
        s = task.reset(rng, 5000)
        a = rng.uniform(task.action_low, task.action_high, (5000, task.action_dim))
        s2 = task.step(s, a)
        r0 = task.objective_reward(s, a, s2)
        assert r0.min() >= lo - 1e-9 and r0.max() <= hi + 1e-9
        r = task.constraint_rewards(s, a, s2)
        assert r.min() >= 0.0 and r.max() <= 1.0


def test_the_thesis_task_is_world():
    task, world = RegionsTask(load_task_config(None)), World(load_task_config(None))
    rng = np.random.default_rng(5)
    s = task.reset(np.random.default_rng(9), 100)
    np.testing.assert_array_equal(s, world.random_states(np.random.default_rng(9), 100))
    a = rng.uniform(-1, 1, (100, 2))
    s2 = task.step(s, a)
    np.testing.assert_array_equal(s2, world.step(s, a))
    np.testing.assert_array_equal(task.constraint_rewards(s, a, s2), world.constraint_rewards(s2))
    assert task.constraint_names == ("red", "blue") and not task.has_objective
    assert task.spec.eta == 0.1 and task.spec.lambda_max == 10.0


def test_diff_drive_kinematics_by_hand():
    t = DiffDriveTask()
    dt = t.step_period
    s = np.array([[5.0, 2.0, 0.0], [5.0, 2.0, np.pi / 2], [9.9, 5.0, 0.0], [3.0, 3.0, 0.0]])
    a = np.array([[1.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 2.0]])
    s2 = t.step(s, a)
    np.testing.assert_allclose(s2[0], [5.0 + dt, 2.0, 0.0], atol=1e-12)  # straight along x
    np.testing.assert_allclose(s2[1], [5.0, 2.0 + 0.5 * dt, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(s2[2], [10.0, 5.0, 0.0], atol=1e-12)  # the wall stops it
    # an arc of radius v / omega = 0.5 turned by omega dt = 1 rad, from heading 0
    rho, dth = 0.5, 2.0 * dt
    np.testing.assert_allclose(
        s2[3], [3.0 + rho * np.sin(dth), 3.0 + rho * (1 - np.cos(dth)), dth], atol=1e-12
    )
    # patrol: full speed counter-clockwise on a circle about the centre is about 1, backwards -1
    p = np.array([[8.0, 5.0, np.pi / 2], [8.0, 5.0, -np.pi / 2]])
    act = np.array([[1.0, 0.0], [1.0, 0.0]])
    r0 = t.objective_reward(p, act, t.step(p, act))
    np.testing.assert_allclose(r0, [1.0, -1.0], atol=0.01)
    # dock and safety indicators of the state landed in
    at = np.array([[8.5, 1.5, 0.0], [5.0, 5.0, 0.0], [0.5, 9.5, 0.0]])
    r = t.constraint_rewards(at, np.zeros((3, 2)), at)
    assert r.tolist() == [[1.0, 1.0], [0.0, 0.0], [0.0, 1.0]]


def test_registry_names_module_class_and_config(tmp_path):
    assert task_class("diff_drive") is DiffDriveTask
    assert task_class("pendulum_budget:PendulumBudgetTask") is PendulumBudgetTask
    cfg = tmp_path / "t.yaml"
    cfg.write_text("task: diff_drive\nrequirements: [0.3, 0.99]\nworld: {v_max: 0.8}\n")
    t = load_task(None, cfg)
    assert isinstance(t, DiffDriveTask) and t.requirements.tolist() == [0.3, 0.99]
    assert t.v_max == 0.8
    moved = tmp_path / "moved.yaml"
    moved.write_text(
        "world:\n  regions:\n    - {name: red, center: [2, 2], radius: 1.5, requirement: 0.35}\n"
        "    - {name: blue, center: [8, 8], radius: 1.5, requirement: 0.35}\n"
    )
    assert load_task("regions", moved).requirements.tolist() == [0.35, 0.35]


@pytest.mark.parametrize(
    "task, text, says",
    [
        ("nope", "", "--task nope: unknown"),
        ("os:path", "", "is not a subclass"),
        ("no_such_module:X", "", "cannot import no_such_module"),
        ("diff_drive", "world: {v_max: fast}\n", "world.v_max: expected float"),
        ("diff_drive", "requirements: [0.2]\n", "requirements: expected 2 value(s)"),
        ("diff_drive", "wrold: {}\n", "unknown key(s) wrold"),
        ("regions", "task: diff_drive\n", "is a config of task 'diff_drive'"),
        ("diff_drive", "dual: {eta: -1}\n", "eta must be > 0"),
    ],
)
def test_a_bad_task_is_one_line_exit_2_and_nothing_written(tmp_path, task, text, says):
    args = ["--task", task]
    if text:
        (tmp_path / "c.yaml").write_text(text)
        args += ["--task-config", str(tmp_path / "c.yaml")]
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "gail_trainer.task_pipeline.job", *args, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and lines[0].startswith("task_job: error:")
    assert not out.exists()


class CostCorridor(gym.Env):
    """A 1-D corridor: reward for moving right, a cost at every step right of x = 5."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1, 1))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        dx = float(np.clip(action[0], -1, 1))
        self.x = float(np.clip(self.x + dx, -10, 10))
        obs = np.array([self.x], np.float32)
        return obs, dx, False, False, {"cost": float(self.x > 5.0)}


def test_gym_adapter_reads_the_info_cost_and_runs_offline():
    cfg = {
        "task": "gym",
        "env": "test_tasks:CostCorridor",
        "constraints": {"key": "cost", "cost_budget_rate": 0.1},
        "run_steps": 50,
    }
    task = GymTask.from_config(cfg)
    assert task.requirements.tolist() == [-0.1] and task.action_dim == 1
    sim = task.make_sim(3, seed=0)
    first = sim.states.copy()
    for _ in range(8):
        s2, r0, r = sim.step(np.ones((3, 1)))
    np.testing.assert_allclose(r0, 1.0)
    np.testing.assert_array_equal(r[:, 0], -(s2[:, 0] > 5.0).astype(float))  # r = -cost
    again = task.make_sim(3, seed=0)
    np.testing.assert_array_equal(first, again.states)  # seeded
    with pytest.raises(TaskError, match="has no 'constraint_rewards'"):
        GymTask.from_config({**cfg, "constraints": {"key": "constraint_rewards"}}).make_sim(
            1, 0
        ).step(np.zeros((1, 1)))


def test_half_cheetah_velocity_is_halfcheetah_v5_with_the_velocity_cost():
    task = load_task("half_cheetah_velocity")
    assert task.requirements.tolist() == [0.975] and task.spec.run_steps == 1000
    sim = task.make_sim(1, seed=3)
    env = gym.make("HalfCheetah-v5")
    obs, _ = env.reset(seed=3 * 1_000_003)  # the sim's first reset of env 0
    np.testing.assert_array_equal(sim.states[0], obs)
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.uniform(-1, 1, (1, 6))
        _, r0, r = sim.step(a)
        obs, rew, _, _, info = env.step(a[0].astype(np.float32))
        assert r0[0] == rew  # the objective is HalfCheetah-v5's reward, to the bit
        assert r[0, 0] == 1.0 - float(info["x_velocity"] > 3.2096)
        np.testing.assert_array_equal(sim.states[0], obs)
    thr = task.velocity_threshold
    assert [task.cost({"x_velocity": v}) for v in (thr - 1e-9, thr, thr + 1e-9, 10.0)] == [
        0.0,
        0.0,
        1.0,
        1.0,
    ]
    budget = load_task("half_cheetah_velocity", None).__class__.from_config({"cost_limit": 50})
    assert budget.requirements.tolist() == [0.95]


def test_half_cheetah_benchmark_units():
    """A run's cost is its steps over the threshold; over the budget means more than 25."""
    task = load_task("half_cheetah_velocity")
    summary = {
        "steps": 1000,
        "objective": {"per_run": [2.5, 2.0, 3.1]},
        "regions": {"speed_ok": {"per_run": [0.975, 0.974, 1.0]}},
    }
    b = task.benchmark(summary)
    assert (b["return_mean"], b["return_worst"]) == (2533.33, 2000.0)
    assert (b["cost_mean"], b["cost_worst"], b["runs_over_budget"]) == (17.0, 26.0, 1)
    assert [p["algorithm"] for p in task.published][0] == "SAC-Lag"
