"""The integrator student (``integrator_mlp``): its memory is Algorithm 2 where the constraint
rewards are linear in the features, it is fitted from demos alone, and it is served from the
policy file as trained."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from test_task_pipeline import ROOT, random_task_policy

from acrl_policy.policy_file import Policy, PolicyFileError, save_policy
from acrl_policy.task_policy import load_task_policy
from acrl_sim.tasks.diff_drive import DiffDriveTask
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.task_pipeline import distill, integrator
from gail_trainer.task_pipeline.evaluate import rollout


def _wander(task, runs, steps, seed):
    """Runs of a random expert, sampled, so that they pass through the dock and the hazards."""
    expert = random_task_policy(task, "expert", seed=7)
    return expert, rollout(expert, task, runs, steps, seed, False, keep_demo=True, labeller=expert)


def test_the_fitted_memory_is_algorithm_2_and_the_policy_file_serves_it(tmp_path):
    task = DiffDriveTask()
    expert, ro = _wander(task, 48, 400, seed=1)
    names = list(task.feature_names)
    visits = ro.features[..., [names.index(n) for n in ("in_dock", "in_hazard_0", "in_hazard_1")]]
    assert (visits.reshape(-1, 3).sum(axis=0) > 30).all(), "the runs must visit every region"
    weights, fit = integrator.fit_memory(task, ro.features, ro.lambdas)
    assert fit["memory_rms"] < 1e-6 and fit["fit_rms"] < 1e-6, fit
    # the units are Algorithm 2 itself: lambda_i += eta (c_i - r_i), scaled by lambda_scale
    eta, scale = task.spec.eta, task.spec.lambda_scale
    c_dock, c_safe = task.dual_requirements
    w = weights["memory.weight_ih"]
    np.testing.assert_allclose(weights["memory.weight_hh"], np.eye(2), atol=1e-5)
    assert w[0, names.index("in_dock")] == pytest.approx(-eta / scale, abs=1e-5)
    for h in ("in_hazard_0", "in_hazard_1"):
        assert w[1, names.index(h)] == pytest.approx(eta / scale, abs=1e-5)
    np.testing.assert_allclose(
        weights["memory.bias"], [eta * c_dock / scale, eta * (c_safe - 1) / scale], atol=1e-5
    )
    # served: the policy file's memory, advanced once per act from step 0, is lambda / scale
    # on runs it was not fitted on
    head = distill._mlp(len(names) + 2, [8], task.action_dim)
    path = save_policy(integrator._export(weights, head, task), tmp_path / "r.json")
    pol = load_task_policy(path, task)
    _, fresh = _wander(task, 8, 400, seed=2)
    memory = pol.initial_memory(8)
    assert memory.shape == (8, 3)
    for t in range(400):
        a = pol.act(fresh.features[t], None, None, True, memory=memory)
        np.testing.assert_allclose(memory[:, :2], fresh.lambdas[t] / scale, atol=1e-5)
        x = np.concatenate([fresh.features[t], memory[:, :2]], axis=-1)
        with torch.no_grad():
            want = torch.tanh(head(torch.from_numpy(x).float())).numpy()
        low, high = task.action_low, task.action_high
        np.testing.assert_allclose(a, low + (want + 1) / 2 * (high - low), atol=1e-5)
    # a file whose memory weights do not fit its architecture is refused
    bad = {**pol.weights, "memory.bias": np.zeros(3)}
    save_policy(Policy(pol.metadata, bad), path)
    with pytest.raises(PolicyFileError, match="do not match the architecture"):
        load_task_policy(path, task)


def test_the_integrator_student_learns_its_teacher_and_keeps_its_memory():
    """A short training on a random expert's demos: the head's error falls over the rounds, the
    exported policy acts closer to the teacher than an untrained head does, and its memory is
    the fitted one."""
    task = DiffDriveTask()
    expert, demo = _wander(task, 32, 200, seed=4)
    cfg = load_profile(config_dir() / "task_pipeline.yaml", "tiny")
    cfg.update(integrator_rounds=2, integrator_epochs=20, dagger_runs=8, eval_runs=4)
    policy, report = integrator.train_integrator(task, demo, cfg, expert, None)
    mse = [r["mse"] for r in report["epochs"]]
    assert len(mse) == 3 and mse[-1] < mse[0], mse
    assert report["memory_fit"]["memory_rms"] < 1e-6
    weights, _ = integrator.fit_memory(task, demo.features, demo.lambdas)
    for k, v in weights.items():
        np.testing.assert_array_equal(policy.weights[k], v)

    def error(pol):
        ro = rollout(pol, task, 8, 200, 99, True, keep_demo=True, labeller=expert)
        return float(np.mean((ro.actions - ro.labels) ** 2))

    untrained = integrator._export(
        weights, distill._mlp(len(task.feature_names) + 2, cfg["integrator_hidden"], 2), task
    )
    assert error(policy) < 0.5 * error(untrained)


@pytest.mark.parametrize("confirmed", [True, False])
def test_rounds_outside_the_imitation_limit_are_judged_last_by_their_js(monkeypatch, confirmed):
    """No round within its imitation limit: none is evaluated on the criterion until the end,
    then the round of least JS that is confirmed is exported (else the last)."""
    task = DiffDriveTask()
    expert, demo = _wander(task, 16, 100, seed=4)
    cfg = load_profile(config_dir() / "task_pipeline.yaml", "tiny")
    cfg.update(integrator_rounds=2, integrator_epochs=1, dagger_runs=2, eval_runs=2)
    js = iter([0.5, 0.2, 0.3])
    monkeypatch.setattr(
        distill, "imitation", lambda *a: {"js": next(js), "limit": 0.1, "met": False}
    )
    judged = []
    monkeypatch.setattr(distill, "_good", lambda summary, floor: judged.append(1) or confirmed)
    policy, report = integrator.train_integrator(task, demo, cfg, expert, np.zeros((101, 16, 3)))
    rows = report["epochs"]
    assert [r["imitation_js"] for r in rows] == [0.5, 0.2, 0.3]
    assert not report["imitation_met"] and report["stopped_at_criterion"] is confirmed
    if confirmed:  # round 1 (JS 0.2) judged first, confirmed: the others never evaluated
        assert report["exported_round"] == 1 and len(judged) == 2  # evaluation + confirmation
        assert [r.get("judged") for r in rows] == [False, None, False] and "margin" in rows[1]
    else:  # every round judged, in order of JS, none confirmed: the last is exported
        assert report["exported_round"] == 2 and len(judged) == 3
        assert all("margin" in r and "judged" not in r for r in rows)


def test_an_unknown_recurrent_memory_is_one_line_and_exit_2(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gail_trainer.task_pipeline.job",
            "--task",
            "diff_drive",
            "--profile",
            "tiny",
            "--set",
            "recurrent_memory=lstm",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "recurrent_memory: 'lstm' is not one of integrator, gru" in proc.stderr
    assert not out.exists()
