"""``bench/benchmark_claim.py --merge``: separate runs' results (a learner and seed each, run in
turn over sessions) combine into one run's figures and last line; results that cannot combine
are one line and exit 2, with nothing written."""

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "benchmark_claim.py"
PROFILE = {"expert_budget": 600000, "baseline_budget": 600000, "final_runs": 100}


def result(path: Path, learner: str, seed: int, ret: float, over: int, profile=PROFILE) -> Path:
    row = {
        "learner": learner,
        "seed": seed,
        "env_steps": 600000,
        "return_mean": ret,
        "return_worst": ret - 10,
        "cost_mean": 5.0,
        "cost_worst": 7 + over,
        "runs_over_budget": over,
    }
    path.write_text(json.dumps({"profile": profile, "wall_s": 100.0, "rows": [row]}))
    return path


def merge(*paths, out: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(BENCH), "--merge", *map(str, paths), "--out", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_separate_runs_merge_into_one_result(tmp_path):
    files = [
        result(tmp_path / "a.json", "expert", 0, 2921.4, 0),
        result(tmp_path / "b.json", "expert", 1, 2900.0, 0),
        result(tmp_path / "c.json", "primal_dual", 0, 2800.0, 2),
    ]
    run = merge(*files, out=tmp_path / "out")
    assert run.returncode == 0, run.stderr
    last = run.stdout.strip().splitlines()[-1]
    assert last.startswith("per-run budget met: A-CRL 2/2 seeds, SAC-Lagrangian 0/1; ")
    assert f"A-CRL return / SAC-Lagrangian return {(2921.4 + 2900.0) / 2 / 2800.0:.3f}" in last
    got = json.loads((tmp_path / "out" / "benchmark_claim.json").read_text())
    assert got["last_line"] == last and got["seeds"] == [0, 1] and got["wall_s"] == 300.0
    assert got["per_learner"]["expert"]["seeds"] == [0, 1]
    assert got["per_learner"]["primal_dual"]["runs_over_budget"] == 2


def test_results_that_cannot_merge_are_one_line_and_write_nothing(tmp_path):
    a = result(tmp_path / "a.json", "expert", 0, 2921.4, 0)
    cases = {
        "twice": (a, result(tmp_path / "b.json", "expert", 0, 2900.0, 0)),
        "profile": (a, result(tmp_path / "c.json", "expert", 1, 1.0, 0, {**PROFILE, "seed": 3})),
        "not a result": (a, tmp_path / "a.json.txt"),
        "missing": (a, tmp_path / "nope.json"),
    }
    (tmp_path / "a.json.txt").write_text("per-run budget met")
    why = {
        "twice": "expert seed 0 is in",
        "profile": "another profile than",
        "not a result": "not a result",
        "missing": "No such file or directory",
    }
    for name, paths in cases.items():
        run = merge(*paths, out=tmp_path / name)
        assert run.returncode == 2, (name, run.stdout)
        lines = run.stderr.strip().splitlines()
        assert len(lines) == 1 and why[name] in lines[0], (name, lines)
        assert not (tmp_path / name).exists()
