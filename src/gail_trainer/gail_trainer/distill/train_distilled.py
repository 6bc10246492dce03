"""train_distilled: distil expert demonstration bags into a lambda-free policy.

    train_distilled --kind memoryless|recurrent --demos out/quick/bags/demos [BAG ...] \\
        --out out/distilled.json [--profile NAME] [--set key=value ...] [--tensorboard DIR]
    train_gail --demos BAG ... --out F.json      # the same, --kind memoryless

``memoryless``: GAIL into pi(s) (thesis Algorithm 3, :mod:`gail_trainer.distill.gail`, profiles
in ``config/gail.yaml``). ``recurrent``: sequence behavioural cloning of a GRU policy over the
pose history (:mod:`gail_trainer.distill.recurrent`, profiles in ``config/recurrent.yaml``).
Both read the bags with the fast reader and the same checks
(:func:`gail_trainer.distill.demos.load_demos`), and write the policy file, its training log
(CSV, one row per evaluation or epoch) and a JSON report beside it. Nothing is written unless
training completes; a bad input exits non-zero with one line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from acrl_policy.policy_file import save_policy
from acrl_sim.bag import BagError, Transitions
from acrl_sim.world import ConfigError, TaskConfig, load_task_config
from gail_trainer.distill.demos import DemoError, load_demos
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.report.evaluate import write_json

#: kind -> (profiles file, policy-file kind)
KINDS = {"memoryless": ("gail.yaml", "distilled"), "recurrent": ("recurrent.yaml", "recurrent")}


def train(
    kind: str,
    cfg: dict[str, Any],
    task: TaskConfig,
    tr: Transitions,
    log_path: Path | None,
    progress: bool = True,
    tensorboard: str | Path | None = None,
):
    """Train a policy of ``kind`` on the demos ``tr``: (policy, report)."""
    if kind == "memoryless":
        from gail_trainer.distill.gail import train_gail

        return train_gail(cfg, task, tr, log_path, progress, tensorboard)
    from gail_trainer.distill.recurrent import train_recurrent

    return train_recurrent(cfg, task, tr, log_path, progress, tensorboard)


def train_to_files(
    kind, cfg, task, tr, out: Path, progress: bool = True, tensorboard: str | Path | None = None
) -> dict[str, Any]:
    """Train, then write ``out`` (+ ``.npz``), ``.train.csv`` and ``.report.json``;
    ``tensorboard``: a folder for the TensorBoard event files (written as training goes)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    log = out.with_suffix(".train.csv")
    tmp_log = log.with_name(f".{log.name}.partial")
    policy, report = train(kind, cfg, task, tr, tmp_log, progress, tensorboard)
    save_policy(policy, out)
    tmp_log.replace(log)
    write_json(out.with_suffix(".report.json"), {"config": cfg, **report})
    return report


def main(argv: list[str] | None = None, kind: str | None = None) -> None:
    prog = "train_gail" if kind else "train_distilled"
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    if kind is None:
        ap.add_argument("--kind", choices=sorted(KINDS), default="memoryless")
    ap.add_argument("--demos", nargs="+", required=True, help="bag folder(s) of demonstrations")
    ap.add_argument("--out", required=True, help="policy file to write (.json)")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--config", default=None, help="profiles YAML (default: the installed one)")
    ap.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=VALUE")
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--tensorboard", default=None, metavar="DIR", help="TensorBoard log folder")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    kind = kind or args.kind
    out = Path(args.out)
    try:
        if out.suffix != ".json":
            raise ConfigError(f"--out {out}: a policy file name must end in .json")
        task = load_task_config(args.task_config)
        profiles = args.config or config_dir() / KINDS[kind][0]
        cfg = load_profile(profiles, args.profile, args.set)
        tr = load_demos(args.demos, task)
        if kind == "memoryless":
            from gail_trainer.distill.learner import init_actor_weights
            from gail_trainer.distill.schedules import check_config

            check_config(cfg, tr)  # what the types cannot say, before any work
            init_actor_weights(cfg, task)
    except (ConfigError, BagError, DemoError) as exc:
        sys.exit(f"{prog}: error: {exc}")
    report = train_to_files(kind, cfg, task, tr, out, not args.no_progress, args.tensorboard)
    sel = report["selected"] or report["history"][-1]
    print(
        f"{kind} policy in {report['wall_s']:.1f} s -> {out}; "
        + ", ".join(
            f"{n} mean {sel[f'{n}_mean']:.3f} worst {sel[f'{n}_worst']:.3f}"
            for n in task.region_names
        )
        + f", imitation JS {sel['js_to_demos']:.4f} (demo split-half "
        + f"{sel['demo_split_half_js']:.4f}); "
        + f"criterion {'met' if sel['meets_criterion'] else 'NOT met'}"
        + (
            ""
            if report.get("stopped_at") is None
            else f"; stopped there at {report['stopped_at']:,} env steps (confirmed)"
        )
    )


def main_gail(argv: list[str] | None = None) -> None:
    """``train_gail``: ``train_distilled --kind memoryless``."""
    main(argv, kind="memoryless")


if __name__ == "__main__":
    main()
