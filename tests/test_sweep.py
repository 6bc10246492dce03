"""Sweeps on Ray Tune (local Ray) and sharded demo generation on Ray workers."""

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from acrl_sim.bag import read_bag
from gail_trainer.pipeline.sweep import TRIAL_RESULT

#: short trainings of the tiny profile: a trial takes seconds
TINY = {
    "expert.total_steps": 12000,
    "expert.eval_every": 6000,
    "expert.eval_runs": 10,
    "expert.eval_steps": 500,
    "job.baseline_steps": 6000,
    "job.eval_runs": 10,
    "job.eval_steps": 500,
}


def write_grid(folder: Path, name: str, values: list, **extra) -> Path:
    grid = {
        "name": name,
        "profile": "tiny",
        "stages": ["expert", "baseline"],
        "seeds": [0],
        "set": {**TINY, **extra},
        "grid": {"task.requirement": values},
    }
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(grid))
    return path


def sweep_cmd(grid: Path, out: Path, workers: int = 2) -> list[str]:
    return [
        sys.executable,
        "-m",
        "gail_trainer.pipeline.sweep",
        "--grid",
        str(grid),
        "--out",
        str(out),
        "--workers",
        str(workers),
    ]


def results(exp: Path) -> list[dict]:
    with open(exp / "results.csv") as f:
        return list(csv.DictReader(f))


def trial_dirs(exp: Path) -> list[Path]:
    return sorted(p for p in exp.iterdir() if p.is_dir() and (p / "params.json").exists())


def wait_for(cond, timeout: float, what: str, proc=None, log: Path | None = None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        got = cond()
        if got:
            return got
        if proc is not None and proc.poll() is not None:
            tail = log.read_text()[-3000:] if log is not None else ""
            pytest.fail(f"{proc.args[:6]} exited ({proc.returncode}) before {what}\n{tail}")
        time.sleep(0.2)
    pytest.fail(f"timed out waiting for {what}")


def test_two_trial_sweep_table_is_the_trials_own_evaluations(tmp_path):
    grid = write_grid(tmp_path, "two", [0.3, 0.45])
    p = subprocess.run(
        sweep_cmd(grid, tmp_path / "out"), capture_output=True, text=True, timeout=1800
    )
    assert p.returncode == 0, p.stderr[-3000:]
    exp = tmp_path / "out" / "two"
    assert "2/2 done" in p.stdout
    assert "ETA" in p.stdout
    rows = results(exp)
    assert len(rows) == 2 * 2 * 2  # trials x methods x regions
    dirs = trial_dirs(exp)
    assert len(dirs) == 2
    for d in dirs:
        point = json.loads((d / TRIAL_RESULT).read_text())["point"]
        # the trial trained on its own task: the point's requirement is in the expert file
        meta = json.loads((d / "expert.json").read_text())
        regions = meta["task"]["world"]["regions"]
        assert [r["requirement"] for r in regions] == [point["task.requirement"]] * 2
        for method, rel in (
            ("expert", "eval_expert/evaluation.json"),
            ("baseline", "eval_baseline/evaluation.json"),
        ):
            ev = json.loads((d / rel).read_text())
            for region, r in ev["regions"].items():
                (row,) = [
                    x
                    for x in rows
                    if x["trial"] == d.name and x["method"] == method and x["region"] == region
                ]
                assert float(row["task.requirement"]) == point["task.requirement"]
                assert float(row["requirement"]) == r["requirement"] == point["task.requirement"]
                assert float(row["mean"]) == r["mean"]
                assert float(row["worst"]) == r["worst"]
                assert float(row["lambda_final_mean"]) == r["lambda_final_mean"]
                assert row["meets_criterion"] == str(ev["meets_criterion"])
    md = (exp / "results.md").read_text()
    assert "| 0.3 | expert |" in md and "| 0.45 | baseline |" in md
    for fig in ("frontier_fraction.png", "frontier_lambda.png", "frontier_largest_met.png"):
        assert (exp / fig).stat().st_size > 10_000, fig


def test_trial_whose_worker_is_killed_is_retried(tmp_path):
    grid = write_grid(tmp_path, "kill", [0.4], **{"expert.total_steps": 30000})
    proc = subprocess.Popen(
        sweep_cmd(grid, tmp_path / "out", workers=1),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    exp = tmp_path / "out" / "kill"
    try:
        pid_file = wait_for(
            lambda: next(iter(exp.glob("*/worker.pid")), None) if exp.exists() else None,
            1200,
            "the trial's worker",
            proc,
        )
        time.sleep(2.0)  # mid-trial: in its imports or training
        os.kill(int(pid_file.read_text()), signal.SIGKILL)
        out, _ = proc.communicate(timeout=1800)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-3000:]
    assert "failed (retrying)" in out
    (d,) = trial_dirs(exp)
    attempts = (d / "attempts.log").read_text().splitlines()
    assert len(attempts) == 2, attempts
    assert (d / TRIAL_RESULT).exists()
    assert len(results(exp)) == 4


def test_interrupted_sweep_resumes_without_rerunning_finished_trials(tmp_path):
    grid = write_grid(tmp_path, "resume", [0.3, 0.35, 0.4])
    cmd = sweep_cmd(grid, tmp_path / "out", workers=1)
    exp = tmp_path / "out" / "resume"
    log = tmp_path / "sweep.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, text=True)
    try:  # Ctrl-C once Tune has the first trial finished (the progress line says so)
        wait_for(lambda: "[sweep] finished" in log.read_text(), 1200, "a finished trial", proc)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, log.read_text()[-3000:]
    finished = {p.parent.name: p.stat().st_mtime_ns for p in exp.glob(f"*/{TRIAL_RESULT}")}
    assert 1 <= len(finished) < 3
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"{len(finished)} of 3 trials finished before" in again.stdout
    for name, mtime in finished.items():  # not rerun: one attempt, the same result file
        assert (exp / name / TRIAL_RESULT).stat().st_mtime_ns == mtime
        assert len((exp / name / "attempts.log").read_text().splitlines()) == 1
    assert len(list(exp.glob(f"*/{TRIAL_RESULT}"))) == 3
    assert len(results(exp)) == 3 * 2 * 2


def test_bad_grid_is_one_line_and_writes_nothing(tmp_path):
    grid = write_grid(tmp_path, "bad", [0.3], **{"expert.no_such_key": 1})
    p = subprocess.run(sweep_cmd(grid, tmp_path / "out"), capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "no_such_key" in p.stderr, p.stderr
    assert not (tmp_path / "out").exists()
    grid = write_grid(tmp_path, "bad2", [0.3], **{"task.green.requirement": 0.2})
    p = subprocess.run(sweep_cmd(grid, tmp_path / "out"), capture_output=True, text=True)
    assert p.returncode == 2 and "task.green.requirement" in p.stderr, p.stderr


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_sharded_bag_reads_back_equal_to_the_one_process_bag(random_expert, tmp_path, storage):
    from acrl_policy.policy_file import load_policy
    from acrl_sim.world import load_task_config
    from gail_trainer.expert.generate_demos import generate_demos

    task = load_task_config(None)
    policy = load_policy(random_expert, task=task)
    kw = {"runs": 7, "steps": 30, "seed": 5, "storage": storage, "batch_runs": 2}
    one = generate_demos(policy, task, tmp_path / "one", **kw)
    two = generate_demos(policy, task, tmp_path / "two", workers=3, **kw)
    assert one["workers"] == 1 and two["workers"] == 3
    meta = yaml.safe_load((tmp_path / "two" / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    assert len(info["relative_file_paths"]) == 3
    assert info["message_count"] == 7 * 30 * 5
    assert sum(f["message_count"] for f in info["files"]) == info["message_count"]
    a, b = read_bag(tmp_path / "one"), read_bag(tmp_path / "two")
    for name in ("states", "lambdas", "actions", "rewards", "run", "step", "done"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.next_states, b.next_states, equal_nan=True)
    assert a.custom_data == b.custom_data and a.custom_data["acrl.policy_kind"] == "expert"
    assert len(a) == 7 * 30 and a.run.max() == 6
    # a different seed gives other transitions (the seed reaches every shard)
    c = generate_demos(policy, task, tmp_path / "c", workers=3, **{**kw, "seed": 6})
    assert c["transitions"] == one["transitions"]
    assert not np.array_equal(read_bag(tmp_path / "c").states, a.states)


def test_sweep_on_a_two_host_ray_cluster(two_hosts, tmp_path):
    """A Ray cluster over two network namespaces (one CPU each): the head and the driver on
    host a, a worker node on host b, token authentication as Ray 2.60 starts it. The sweep's
    two trials run one on each host and both finish."""
    a, b = two_hosts
    ray_bin = Path(sys.executable).with_name("ray")
    env = {
        **{k: v for k, v in os.environ.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"},
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN": os.urandom(16).hex(),
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    common = ["--num-cpus=1", "--disable-usage-stats", "--block"]
    temp = Path(f"/tmp/acrl-ray-{os.getpid()}")  # Ray's socket paths must stay short

    def on(ns: str, name: str, *args: str) -> subprocess.Popen:
        log = open(tmp_path / f"ray_{name}.log", "w")  # noqa: SIM115 - the node's lifetime
        return subprocess.Popen(
            ["ip", "netns", "exec", ns, str(ray_bin), "start", *args, *common],
            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip

    def started(name: str) -> bool:
        return "Ray runtime started" in (tmp_path / f"ray_{name}.log").read_text()

    nodes = [
        on(a, "head", "--head", "--port=6391", "--node-ip-address=10.231.7.1",
           "--include-dashboard=false", f"--temp-dir={temp}-a")
    ]  # fmt: skip
    try:
        wait_for(lambda: started("head"), 120, "the head", nodes[0], tmp_path / "ray_head.log")
        nodes.append(
            on(b, "node", "--address=10.231.7.1:6391", "--node-ip-address=10.231.7.2",
               f"--temp-dir={temp}-b")
        )  # fmt: skip
        wait_for(lambda: started("node"), 120, "host b's node", nodes[1], tmp_path / "ray_node.log")
        time.sleep(2)  # its registration with the head
        grid = write_grid(tmp_path, "hosts", [0.3, 0.4], **{"expert.total_steps": 30000})
        cmd = [*sweep_cmd(grid, tmp_path / "out"), "--address", "10.231.7.1:6391"]
        cmd.remove("--workers")
        cmd.remove("2")
        p = subprocess.run(
            ["ip", "netns", "exec", a, *cmd], env=env, capture_output=True, text=True, timeout=1800
        )
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
        assert "on 2 CPU(s)" in p.stdout
    finally:
        for n in nodes:  # ray start --block stops its node's processes on SIGTERM
            with contextlib.suppress(ProcessLookupError):
                os.killpg(n.pid, signal.SIGTERM)
        for n in nodes:
            try:
                n.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(n.pid, signal.SIGKILL)
        for suffix in ("a", "b"):
            shutil.rmtree(f"{temp}-{suffix}", ignore_errors=True)
    exp = tmp_path / "out" / "hosts"
    hosts = {
        line.split(" node ")[1]
        for d in trial_dirs(exp)
        for line in (d / "attempts.log").read_text().splitlines()
    }
    assert hosts == {"10.231.7.1", "10.231.7.2"}, hosts
    assert len(results(exp)) == 2 * 2 * 2


def test_trial_failing_twice_ends_the_sweep_with_one_line(tmp_path):
    # no evaluation runs: every attempt's evaluation fails (min of nothing), after training
    grid = write_grid(tmp_path, "fails", [0.4], **{"job.eval_runs": 0, "expert.eval_runs": 0})
    p = subprocess.run(
        sweep_cmd(grid, tmp_path / "out", workers=1), capture_output=True, text=True, timeout=1800
    )
    assert p.returncode == 1, p.stdout[-2000:] + p.stderr[-2000:]
    (line,) = [x for x in p.stderr.splitlines() if x.startswith("sweep:")]
    assert "1 of 1 trials failed twice" in line, line
    (d,) = trial_dirs(tmp_path / "out" / "fails")
    assert len((d / "attempts.log").read_text().splitlines()) == 2
    assert not (d / TRIAL_RESULT).exists()


def test_a_task_api_sweep_runs_the_task_pipeline_per_trial(tmp_path):
    """A grid with ``task``: each trial is the task pipeline's offline job at its point; the
    table's rows are the trials' own summaries, the objective one more region."""
    grid = {
        "name": "dd",
        "task": "diff_drive",
        "profile": "tiny",
        "seeds": [0],
        "set": {"job.demo_runs": 4, "job.final_runs": 6},
        "grid": {"job.expert_budget": [10000, 20000]},
    }
    path = tmp_path / "dd.yaml"
    path.write_text(yaml.safe_dump(grid))
    p = subprocess.run(
        sweep_cmd(path, tmp_path / "out"), capture_output=True, text=True, timeout=1800
    )
    assert p.returncode == 0, p.stderr[-3000:]
    exp = tmp_path / "out" / "dd"
    rows = results(exp)
    methods = ("expert", "primal_dual", "unconstrained", "recurrent", "memoryless")
    assert len(rows) == 2 * len(methods) * 3  # trials x methods x (dock, safe, objective)
    for d in trial_dirs(exp):
        point = json.loads((d / TRIAL_RESULT).read_text())["point"]
        summary = json.loads((d / "summary.json").read_text())
        assert summary["profile"]["expert_budget"] == point["job.expert_budget"]
        assert summary["profile"]["demo_runs"] == 4 and summary["graph"] == {}
        assert summary["training"]["expert"]["env_steps"] <= point["job.expert_budget"]
        for m in methods:
            s = summary["policies"][m]
            mine = {r["region"]: r for r in rows if r["trial"] == d.name and r["method"] == m}
            assert float(mine["objective"]["mean"]) == s["objective"]["mean"]
            assert float(mine["objective"]["worst"]) == s["objective"]["worst"]
            for region in ("dock", "safe"):
                assert float(mine[region]["mean"]) == s["regions"][region]["mean"]
                assert float(mine[region]["worst"]) == s["regions"][region]["worst"]
                assert float(mine[region]["requirement"]) == s["regions"][region]["requirement"]
    md = (exp / "results.md").read_text()
    assert "| 10000 | expert |" in md and "| 20000 | memoryless |" in md
    # a task-API grid takes task.config and job.* only; a bad one is one line, nothing written
    bad = {**grid, "name": "bad", "set": {"expert.total_steps": 1}}
    path.write_text(yaml.safe_dump(bad))
    p = subprocess.run(sweep_cmd(path, tmp_path / "out2"), capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert "expert.total_steps" in p.stderr and not (tmp_path / "out2").exists()
    path.write_text(yaml.safe_dump({**grid, "name": "bad", "task": "no_such_task"}))
    p = subprocess.run(sweep_cmd(path, tmp_path / "out2"), capture_output=True, text=True)
    assert p.returncode == 2 and "no_such_task" in p.stderr and not (tmp_path / "out2").exists()


class _Planted:
    """A pickle that, if anything unpickled it, would create ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return (Path.touch, (self.path,))


def test_a_sweep_folder_others_could_write_is_refused_before_it_is_unpickled(tmp_path):
    """Resuming unpickles the sweep folder (Tuner.restore): a folder entry writable by
    others, or a symlink, is one line and exit 2, and nothing in it is unpickled."""
    import pickle

    from gail_trainer.pipeline.profiles import content_hash
    from gail_trainer.pipeline.sweep import GRID_FILE, check_restorable, load_grid

    grid_path = write_grid(tmp_path, "planted", [0.3])
    grid = load_grid(grid_path)
    exp = tmp_path / "out" / grid.name
    exp.mkdir(parents=True, mode=0o755)
    (exp / GRID_FILE).write_text(json.dumps({"hash": content_hash(grid.to_dict())}))
    marker = tmp_path / "unpickled"
    pkl = exp / "tuner.pkl"
    pkl.write_bytes(pickle.dumps(_Planted(marker)))
    os.chmod(pkl, 0o644)
    check_restorable(exp)  # ours and not writable by others: accepted
    os.chmod(pkl, 0o666)
    p = subprocess.run(sweep_cmd(grid_path, tmp_path / "out"), capture_output=True, text=True)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and "tuner.pkl: is writable by group or others" in p.stderr
    assert not marker.exists()
    os.chmod(pkl, 0o644)
    (exp / "trial_0").mkdir()
    (exp / "trial_0" / "result.json").symlink_to(tmp_path / "elsewhere.json")
    p = subprocess.run(sweep_cmd(grid_path, tmp_path / "out"), capture_output=True, text=True)
    assert p.returncode == 2 and "result.json: is a symlink" in p.stderr, p.stderr
    assert not marker.exists()
