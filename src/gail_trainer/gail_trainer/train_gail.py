"""train_gail: distil expert demonstration bags into a plain policy pi(s) with GAIL.

    train_gail --demos out/quick/bags/demos [BAG ...] --out out/distilled.json \\
        [--profile default|plain] [--set key=value ...]

Reads the bags with the fast reader, checks they are expert demonstrations of this task, runs
:func:`gail_trainer.gail.train_gail` and writes the policy file, its training log (CSV, one row
per evaluation) and a JSON report beside it. Nothing is written unless training completes.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np

from acrl_policy.policy_file import save_policy
from acrl_sim.bag import BagError, Transitions, read_bag
from acrl_sim.world import ConfigError, TaskConfig, World, load_task_config
from gail_trainer.evaluate import write_json
from gail_trainer.profiles import config_dir, load_profile


class DemoError(ValueError):
    """Demonstrations that cannot be used; the message names the bag and the problem."""


def check_demos(tr: Transitions, task: TaskConfig, path: str | Path) -> None:
    """Raise :class:`DemoError` unless ``tr`` holds expert steps of ``task``."""
    kind = tr.custom_data.get("acrl.policy_kind")
    if kind is not None and kind != "expert":
        raise DemoError(f"{path}: recorded from a {kind} policy, GAIL needs expert demonstrations")
    if "acrl.task" in tr.custom_data:
        recorded = json.loads(tr.custom_data["acrl.task"])
        if recorded != task.to_dict():
            diff = sorted(
                k
                for k in set(recorded) | set(task.to_dict())
                if recorded.get(k) != task.to_dict().get(k)
            )
            raise DemoError(f"{path}: made with a different task config (differs in {diff})")
    if tr.region_labels and tr.region_labels != task.region_names:
        raise DemoError(f"{path}: regions {tr.region_labels}, the task has {task.region_names}")
    world = World(task)
    expected = world.constraint_rewards(tr.states)
    wrong = np.flatnonzero((expected != tr.rewards).any(axis=1))
    if len(wrong):
        raise DemoError(
            f"{path}: {len(wrong)} of {len(tr)} recorded region rewards disagree with this task's "
            f"regions (first at step {wrong[0]}): made with a different task config"
        )
    ok = ~tr.done
    moved = world.step(tr.states[ok], tr.actions[ok])
    if ok.any() and np.abs(moved - tr.next_states[ok]).max() > 1e-4:
        raise DemoError(f"{path}: recorded s' != clip(s + step * a): different dynamics")
    if (tr.lambdas == 0).all() and len(tr) > 100:
        raise DemoError(f"{path}: lambda is 0 throughout: no dual updater, not an expert run")


def load_demos(paths: list[str], task: TaskConfig) -> Transitions:
    """Read and check every bag; concatenate them (run ids kept distinct)."""
    parts: list[Transitions] = []
    for p in paths:
        tr = read_bag(p, task.num_regions)
        check_demos(tr, task, p)
        parts.append(tr)
    if len(parts) == 1:
        return parts[0]
    offset, runs = 0, []
    for tr in parts:
        runs.append(tr.run + offset)
        offset += int(tr.run.max()) + 1
    arrays = {
        f.name: np.concatenate([getattr(tr, f.name) for tr in parts])
        for f in fields(Transitions)
        if f.name not in ("region_labels", "custom_data", "run")
    }
    return Transitions(
        **arrays,
        run=np.concatenate(runs),
        region_labels=parts[0].region_labels,
        custom_data=parts[0].custom_data,
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Distil expert demonstration bags with GAIL.")
    ap.add_argument("--demos", nargs="+", required=True, help="bag folder(s) of demonstrations")
    ap.add_argument("--out", required=True, help="policy file to write (.json)")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--config", default=None, help="profiles YAML (default: the installed one)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        if out.suffix != ".json":
            raise ConfigError(f"--out {out}: a policy file name must end in .json")
        task = load_task_config(args.task_config)
        cfg = load_profile(args.config or config_dir() / "gail.yaml", args.profile, args.set)
        tr = load_demos(args.demos, task)
    except (ConfigError, BagError, DemoError) as exc:
        sys.exit(f"train_gail: error: {exc}")
    from gail_trainer.gail import train_gail

    out.parent.mkdir(parents=True, exist_ok=True)
    log = out.with_suffix(".train.csv")
    tmp_log = log.with_name(f".{log.name}.partial")
    policy, report = train_gail(cfg, task, tr, tmp_log, progress=not args.no_progress)
    save_policy(policy, out)
    tmp_log.replace(log)
    write_json(out.with_suffix(".report.json"), {"config": cfg, **report})
    sel = report["selected"] or (report["history"][-1] if report["history"] else report["start"])
    print(
        f"{report['env_steps']} env steps in {report['wall_s']:.1f} s -> {out}; "
        + ", ".join(
            f"{n} mean {sel[f'{n}_mean']:.3f} worst {sel[f'{n}_worst']:.3f}"
            for n in task.region_names
        )
        + f", JS to demos {sel['js_to_demos']:.4f} (demo split-half "
        f"{report['demo_split_half_js']:.4f})"
    )


if __name__ == "__main__":
    main()
