"""A baseline paced by the expert (:mod:`gail_trainer.task_pipeline.pace`) trains exactly as if
it had waited for the expert's budget, and a failed expert stops it in one line."""

import threading
import time

import numpy as np
import pytest

from acrl_sim.tasks.diff_drive import DiffDriveTask
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.task_pipeline import learners, pace


def _cfg():
    cfg = load_profile(config_dir() / "task_pipeline.yaml", "tiny")
    cfg.update(expert_budget=20_000, eval_every=1_000, learning_starts=500)
    return cfg


def test_a_paced_baseline_equals_one_trained_at_the_experts_count(tmp_path):
    task, cfg = DiffDriveTask(), _cfg()
    final = 188 * cfg["num_envs"]  # where the lead stops, well before its budget
    path = tmp_path / "expert.pace.json"
    pace.write(path)

    def lead():  # the expert's progress, slower than the follower: it must wait
        for steps in range(0, final, 4 * cfg["num_envs"]):
            pace.write(path, steps)
            time.sleep(0.05)
        pace.write(path, final, final=True)

    slowest = final // (4 * cfg["num_envs"]) * 0.05  # the lead's time to its final count

    writer = threading.Thread(target=lead)
    writer.start()
    paced, rep = learners.train(task, cfg, "primal_dual", None, pace_file=path)
    writer.join()
    waited, want = learners.train(task, cfg, "primal_dual", final)
    assert rep["wall_s"] >= slowest  # it could not end before the lead did
    assert rep["env_steps"] == want["env_steps"] == rep["budget"] == final
    assert rep["config_hash"] == want["config_hash"]
    assert rep["multiplier_final"] == want["multiplier_final"]
    assert [e["env_steps"] for e in rep["evaluations"]] == [
        e["env_steps"] for e in want["evaluations"]
    ]
    assert paced.weights.keys() == waited.weights.keys()
    for name, w in waited.weights.items():
        np.testing.assert_array_equal(paced.weights[name], w, err_msg=name)


def test_a_failed_expert_stops_its_followers_in_one_line(tmp_path):
    task, cfg = DiffDriveTask(), _cfg()
    path = tmp_path / "expert.pace.json"
    pace.write(path, abort="RuntimeError: boom")
    with pytest.raises(pace.PaceError, match=r"^the expert failed \(RuntimeError: boom\)"):
        learners.train(task, cfg, "unconstrained", None, pace_file=path)
    with pytest.raises(ValueError, match="a budget"):
        learners.train(task, cfg, "expert", None, pace_file=path)
