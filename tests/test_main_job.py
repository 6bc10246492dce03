"""The main job on the tiny profile: every stage's outputs, the report, resuming."""

import json
import signal
import socket
import subprocess
import sys
import time

import pytest

from gail_trainer.report.summary import FIGURES

pytestmark = pytest.mark.graph


def main_job_cmd(out, *extra: str) -> list[str]:
    """The main job on the tiny profile, writing under ``out``."""
    return [
        sys.executable,
        "-m",
        "gail_trainer.pipeline.main_job",
        "--profile",
        "tiny",
        "--out",
        str(out),
        *extra,
    ]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_tiny_main_job_writes_every_output_and_resumes(installed, tmp_path):
    port = free_port()
    cmd = main_job_cmd(tmp_path)
    first = subprocess.run(
        [*cmd, "--foxglove", f"127.0.0.1:{port}", "--eta", "yes"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert first.returncode == 0, first.stderr[-2000:]
    out = tmp_path / "tiny"
    for name in ("graph_expert", "graph_distilled", "graph_recurrent"):  # one bridge each
        log = (out / "logs" / name / "foxglove_bridge.log").read_text()
        assert f"serving ws://127.0.0.1:{port}" in log, log
    for stage in ("expert", "baseline", "gail", "recurrent"):  # the training curves
        assert list((out / "tb" / stage).glob("events.out.tfevents.*")), stage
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
    # the report: every figure, and its numbers are the stages' own
    report = (out / "report.md").read_text()
    for _, rel, _ in FIGURES:
        assert (out / rel).stat().st_size > 0, rel
        assert f"]({rel})" in report, rel
    summary = json.loads((out / "summary.json").read_text())
    cmp = json.loads((out / "eval_distilled" / "comparison.json").read_text())
    rec = json.loads((out / "eval_recurrent" / "comparison.json").read_text())
    expert_eval = json.loads((out / "eval_expert" / "evaluation.json").read_text())
    table = json.loads((out / "eval_tabular" / "evaluation.json").read_text())
    pol = summary["policies"]
    for name in ("red", "blue"):
        for key in ("mean", "worst"):
            for label, source in [
                ("GAIL distilled pi(s)", cmp["distilled"]),
                ("recurrent distilled", rec["distilled"]),
                ("A-CRL expert", expert_eval),
                ("tabular bound", table),
            ]:
                v = pol[label]["regions"][name][key]
                assert v == source["regions"][name][key], (label, name, key)
                assert f"{v:.4f}" in report, (label, name, key)
    for label, c in (("GAIL distilled pi(s)", cmp), ("recurrent distilled", rec)):
        assert pol[label]["occupancy_js"] == c["occupancy_js"]
        assert pol[label]["imitation_js"] == c["imitation"]["imitation_js"]
        assert f"{c['imitation']['imitation_js']:.4f}" in report
    # criteria from the task: per run for the expert and the recurrent policy, in expectation
    # for pi(s); the recurrent evaluation carries the memory probe
    assert pol["A-CRL expert"]["criterion"]["worst"] == {"red": 0.39, "blue": 0.39}
    assert pol["recurrent distilled"]["criterion"] == pol["A-CRL expert"]["criterion"]
    assert pol["GAIL distilled pi(s)"]["criterion"]["worst"] is None
    assert set(rec["distilled"]["memory_probe"]["regions"]) == {"red", "blue"}
    assert len(rec["distilled"]["regions"]["red"]["per_run"]) == 20
    assert json.loads((out / "recurrent.json").read_text())["kind"] == "recurrent"
    for kind in ("expert", "distilled", "recurrent"):
        g = json.loads((out / f"graph_{kind}.json").read_text())
        assert list(summary["graphs"][kind]["time_fraction"].values()) == g["time_fraction"]
        assert g["check"]["steps_in_order"] and g["check"]["max_lambda_error"] == 0.0
        # the recorded bag agrees with evaluate() within sampling error
        bve = g["bag_vs_evaluate"]
        assert bve["bag_steps"] == g["steps"]
        for name, r in bve["regions"].items():
            assert r["bag"] == pytest.approx(g["time_fraction"][g["regions"].index(name)])
            assert abs(r["z"]) < 4.5, bve
    assert json.loads((out / "distilled.json").read_text())["kind"] == "distilled"
    # the ETA printed first, then beside every stage's wall time and budget
    assert first.stdout.startswith("[eta] tiny profile on this machine")
    plan = json.loads((out / "eta.json").read_text())
    for name, st in summary["stages"].items():
        assert st["eta_s"] == plan["stages"][name]["eta_s"] >= 0 and st["budget"], name
        assert f"| {name} | {st['budget']} | {st['wall_s']:.1f} " in report, name
    # the recurrent training ran in its own process alongside GAIL's stages: the job's total
    # counts the time it waited for it, not its wall time
    rec_stage = summary["stages"]["recurrent"]
    assert rec_stage["waited_s"] >= 0 and rec_stage["wall_s"] > 0
    assert "[recurrent] running alongside in process" in first.stdout
    assert (out / "recurrent.log").read_text().count("[recurrent] done in") == 1
    assert summary["total_wall_s"] == pytest.approx(
        sum(st.get("waited_s", st["wall_s"]) for st in summary["stages"].values()), abs=0.1
    )
    assert summary["total_eta_s"] == plan["total_eta_s"]
    assert "report" in first.stdout and str(out / "report.md") in first.stdout
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert second.returncode == 0
    assert "running" not in second.stdout  # every stage skipped: same config, outputs there


def test_interrupted_during_gail_resumes_without_redoing_finished_stages(installed, tmp_path):
    cmd = main_job_cmd(tmp_path, "--gail-set", "total_steps=100000")
    # SIGINT at its default disposition in the child: a test runner started in the
    # background (``cmd &``) ignores SIGINT, and a child would inherit that
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("[gail] running"):
            break
    time.sleep(4.0)  # inside the GAIL loop (100k steps take ~30 s)
    proc.send_signal(signal.SIGINT)
    rest, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted; finished stages are kept" in err
    out = tmp_path / "tiny"
    assert "[gail] done" not in rest
    assert not (out / ".gail.done.json").exists()
    assert not (out / "distilled.json").exists()  # nothing that looks complete
    assert not (out / "distilled.train.csv").exists()
    assert (out / ".demos.done.json").exists()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    for stage in ("expert", "evaluate_expert", "baseline", "graph_expert", "demos"):
        assert f"[{stage}] running" not in again.stdout  # finished stages are skipped
    assert "[gail] running" in again.stdout and "[gail] done" in again.stdout
    assert (out / "report.md").exists()


def test_a_training_alongside_that_fails_stops_the_job_naming_its_log(tmp_path):
    """The recurrent training runs in a child process; if it fails, the job exits with a
    line naming the stage, its exit code and its log (with the log's last lines), and no
    marker says the stage is done."""
    from acrl_sim.world import load_task_config
    from gail_trainer.pipeline import stages as mj
    from gail_trainer.pipeline.profiles import config_dir, load_profile

    task = load_task_config(None)
    cfg = load_profile(config_dir() / "recurrent.yaml", "default")
    st_d = mj.Stage(tmp_path, "demos", ["no demos"], False)
    missing = tmp_path / "bags" / "demos"  # no bag here: the child's load_demos fails
    args = (tmp_path, "recurrent", ("recurrent", "recurrent"), cfg, mj.recurrent_message)
    stage = mj.train_stage(*args, missing, st_d, task, False, run=False)
    child = mj.Alongside(stage, tmp_path / "recurrent.log", (*args, missing, st_d, task))
    with pytest.raises(SystemExit) as exc:
        child.join()
    child.stop()
    first = str(exc.value.code).splitlines()[0]
    assert first.startswith("main_job: error: the recurrent training exited with 1;"), first
    assert str(tmp_path / "recurrent.log") in first
    assert str(missing) in str(exc.value.code)  # the child's own error, from its log
    assert not (tmp_path / ".recurrent.done.json").exists()


def test_an_unknown_recurrent_profile_is_one_line_and_writes_nothing(tmp_path):
    run = subprocess.run(
        main_job_cmd(tmp_path, "--recurrent-profile", "nope"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode != 0
    assert run.stderr.strip().count("\n") == 0, run.stderr
    assert "no profile 'nope'" in run.stderr and "recurrent.yaml" in run.stderr
    assert not any((tmp_path / "tiny").iterdir())
