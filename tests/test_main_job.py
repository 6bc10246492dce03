"""The main job on the tiny profile: every stage's outputs, and a rerun skips them all."""

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.graph


def test_tiny_main_job_writes_every_output_and_resumes(installed, tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "gail_trainer.main_job",
        "--profile",
        "tiny",
        "--out",
        str(tmp_path),
    ]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    out = tmp_path / "tiny"
    for f in [
        "expert.json",
        "expert.npz",
        "expert.train.csv",
        "baseline.json",
        "graph_expert.json",
        "expert_vs_baseline.png",
        "bags/graph_expert/metadata.yaml",
        "bags/demos/metadata.yaml",
    ]:
        assert (out / f).exists(), f
    for d in ["eval_expert", "eval_baseline"]:
        ev = json.loads((out / d / "evaluation.json").read_text())
        assert ev["runs"] == 20 and ev["steps"] == 1000
        for png in ev["files"].values():
            assert (out / d / png).stat().st_size > 0
    graph = json.loads((out / "graph_expert.json").read_text())
    assert graph["steps"] == 500 and graph["check"]["steps_in_order"]
    assert graph["check"]["max_lambda_error"] == 0.0
    assert (
        f"{graph['time_fraction'][0]:.3f}" in first.stdout
    )  # the summary shows the stage's figure
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert second.returncode == 0
    assert "running" not in second.stdout  # every stage skipped: same config, outputs there
