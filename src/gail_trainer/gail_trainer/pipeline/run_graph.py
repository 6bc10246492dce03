"""run_graph: start sim_node, dual_updater_node and policy_node as processes, run T steps.

The stand-in for a launch file (no ``launch`` on this machine): each node is its own process
over DDS, found through the ament index like ``ros2 run``. An in-process monitor records every
step; the summary gives the time fraction in each region and lambda, and checks the run
against the offline cores (s' = clip(s + step * a), lambda = Algorithm 2 on the rewards).

    run_graph --policy out/expert.json --steps 3000 --seed 1
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import PolicyFileError, load_policy
from acrl_sim.launch import LaunchError, NodeProcess, graph_env, graph_key, wait_until
from acrl_sim.monitor import GraphMonitor, Recording
from acrl_sim.world import ConfigError, TaskConfig, World, load_task_config
from dual_updater.dual import DualDynamics, dual_trajectory


@dataclass
class GraphRun:
    recording: Recording
    summary: dict[str, Any]
    wall_s: float  #: from starting the processes to the sim's exit
    steps_per_s: float  #: lock-step rate between the first and the last pose


def check_recording(rec: Recording, task: TaskConfig, steps: int) -> dict[str, Any]:
    """Compare a recorded run with the offline cores; returns the figures of the check."""
    a = rec.arrays()
    world = World(task)
    n = min(len(a["poses"]), len(a["actions"]))
    in_order = bool(
        np.array_equal(a["pose_steps"], np.arange(len(a["pose_steps"])))
        and np.array_equal(a["action_steps"], np.arange(len(a["action_steps"])))
    )
    if n > 1:
        predicted = world.step(a["poses"][: n - 1], a["actions"][: n - 1])
        dyn_err = float(np.abs(predicted - a["poses"][1:n]).max())
    else:
        dyn_err = float("nan")  # nothing to check
    rewards_ok = bool(
        len(a["rewards"]) == len(a["poses"])
        and np.array_equal(a["rewards"], world.constraint_rewards(a["poses"]))
    )
    out: dict[str, Any] = {
        "steps_expected": steps,
        "messages": {k: int(len(v)) for k, v in a.items() if not k.endswith("_steps")},
        "steps_in_order": in_order,
        "max_dynamics_error": dyn_err,
        "rewards_match_world": rewards_ok,
    }
    if len(a["lambdas"]):
        offline = dual_trajectory(a["rewards"], task.requirements, task.dual.eta, task.dual.epoch)
        k = min(len(offline), len(a["lambdas"]))
        out["max_lambda_error"] = float(np.abs(offline[:k] - a["lambdas"][:k]).max())
    return out


def summarize(rec: Recording, task: TaskConfig, steps: int) -> dict[str, Any]:
    a = rec.arrays()
    if not len(a["rewards"]):  # a poses-only recording
        return {"steps": int(len(a["poses"])), "regions": task.region_names}
    r = a["rewards"][:steps]
    lam = dual_trajectory(r, task.requirements, task.dual.eta, task.dual.epoch)
    dual = DualDynamics(task.requirements, task.dual.eta, task.dual.epoch)
    for row in r:
        dual.step(row)
    final = dual.lambdas  # after the last step's rewards
    return {
        "steps": int(len(r)),
        "regions": task.region_names,
        "requirements": task.requirements.tolist(),
        "time_fraction": r.mean(axis=0).tolist() if len(r) else [],
        "lambda_final": final.tolist(),
        "lambda_mean": lam.mean(axis=0).tolist() if len(lam) else [],
        "check": check_recording(rec, task, steps),
        "diagnostics": rec.diagnostics,
    }


def run_graph(
    policy_file: str | Path,
    steps: int,
    task_config: str | Path | None = None,
    seed: int = 0,
    deterministic: bool = False,
    with_dual: bool = True,
    domain_id: int | None = None,
    log_dir: str | Path | None = None,
    start: tuple[float, float] | None = None,
    timeout: float | None = None,
    monitor_hook=None,
    hold_start: bool = False,
    full_record: bool = True,
    sim_params: dict[str, Any] | None = None,
    record_bag: str | Path | None = None,
    storage: str = "mcap",
    expect_kind: str | None = None,
    foxglove: str | None = None,
    foxglove_public: bool = False,
    authenticate: bool = True,
    recorder_env: dict[str, str] | None = None,
) -> GraphRun:
    """Run the three-node graph for ``steps`` lock-step steps and return what it did.

    ``domain_id`` isolates the run (localhost discovery); ``monitor_hook(monitor)`` is called
    once the graph is up (tests use it to inject messages). ``hold_start`` makes the sim wait
    for one more pose subscriber before step 0, which the hook creates once it is ready
    (``monitor.release_start()``): what it does then meets the run near its start, however
    long discovery took. ``sim_params``
    override the sim's parameters (e.g. ``mode=free_running``). ``record_bag`` also runs the
    recorder (``record``) into that bag folder, matched before step 0 and closed after the
    last step. ``foxglove`` (``HOST:PORT``) also runs ``foxglove_bridge`` serving there,
    matched before step 0 (the Foxglove app reconnects by itself when a later run's bridge
    takes the port).
    ``full_record=False`` records poses only (benchmarks): the summary then has no reward-based
    figures. Step messages are authenticated with a key made for this graph in a private
    folder (or ``$ACRL_KEY_FILE``'s, :func:`acrl_sim.launch.graph_key`); ``authenticate=False``
    runs the graph without (every node then takes any well-formed message). ``recorder_env``
    adds to the recorder's environment (a test gives it a Fast DDS profile with a longer lease).
    """
    if hold_start and monitor_hook is None:
        raise ValueError("hold_start needs a monitor_hook to release the sim")
    task = load_task_config(task_config)
    policy = load_policy(policy_file, task=task)
    if expect_kind is not None and policy.kind != expect_kind:
        raise PolicyFileError(
            f"{policy_file}: a {policy.kind} policy file, but {expect_kind} is required"
        )
    if policy.is_expert and not with_dual:
        raise ValueError(f"{policy_file}: an expert policy needs the dual updater")
    if foxglove is not None:
        fox_host, _, fox_port = foxglove.rpartition(":")
        if not fox_host or not fox_port.isdigit():
            raise ValueError(f"foxglove {foxglove!r}: expected HOST:PORT")
        from acrl_sim.live_view import is_loopback

        if not (foxglove_public or is_loopback(fox_host)):
            raise ValueError(
                f"foxglove host {fox_host} is not a loopback address and the stream has no "
                "authentication: add --foxglove-public to serve it anyway"
            )
    domain = random.Random().randrange(1, 200) if domain_id is None else domain_id
    logs = Path(log_dir) if log_dir else None
    task_param: dict[str, Any] = {"task_config": str(task_config) if task_config else ""}
    # the recorder always logs, so that its failure can quote its counts
    scratch = tempfile.TemporaryDirectory(prefix="acrl_record_")
    key_file = graph_key(scratch.name) if authenticate else None
    if not authenticate:
        task_param["authenticate"] = False
    env = graph_env(domain, key_file=key_file)
    monitor = GraphMonitor(
        task.region_names,
        domain_id=domain,
        full=full_record,
        expect_lambda=with_dual,
        key_file=key_file or "",
        authenticate=authenticate,
    )
    mon = int(full_record)
    rec_n = int(record_bag is not None)
    fox_n = int(foxglove is not None)
    procs: list[NodeProcess] = []
    t0 = time.monotonic()
    try:
        if record_bag is not None:
            procs.append(
                NodeProcess(
                    "acrl_sim",
                    "record",
                    {
                        **task_param,
                        "output": str(record_bag),
                        "storage": storage,
                        "exit_after_steps": steps,
                        "expect_lambda": with_dual,
                    },
                    env={**env, **(recorder_env or {})},
                    log_path=(logs or Path(scratch.name)) / "record.log",
                )
            )
        if foxglove is not None:
            procs.append(
                NodeProcess(
                    "acrl_sim",
                    "foxglove_bridge",
                    {
                        **task_param,
                        "host": fox_host,
                        "port": int(fox_port),
                        "public": foxglove_public,
                        "expect_lambda": with_dual,
                    },
                    env=env,
                    log_path=logs and logs / "foxglove_bridge.log",
                )
            )
        if with_dual:
            procs.append(
                NodeProcess(
                    "dual_updater",
                    "dual_updater_node",
                    {
                        **task_param,
                        "wait_lambda_subscribers": mon + rec_n + fox_n + int(policy.is_expert),
                    },
                    env=env,
                    log_path=logs and logs / "dual_updater_node.log",
                )
            )
        procs.append(
            NodeProcess(
                "acrl_policy",
                "policy_node",
                {
                    **task_param,
                    "policy_file": str(policy_file),
                    "seed": seed,
                    "deterministic": deterministic,
                    "wait_action_subscribers": 1 + mon + rec_n + fox_n,
                },
                env=env,
                log_path=logs and logs / "policy_node.log",
            )
        )
        sim_extra = sim_params or {}
        sim_params = {
            **task_param,
            "max_steps": steps,
            "seed": seed,
            "wait_pose_subscribers": 2 + rec_n + fox_n + int(hold_start),
            "wait_reward_subscribers": mon + rec_n + int(with_dual),
            "wait_action_publishers": 1,
            # every follower hears its writers before step 0 (acrl_sim.start_gate): the
            # monitor, the recorder, the bridge, the policy and the dual updater
            "wait_ready_subscribers": 2 + rec_n + fox_n + int(with_dual),
        }
        if start is not None:
            sim_params.update(random_start=False, start_x=start[0], start_y=start[1])
        sim_params.update(sim_extra)
        sim = NodeProcess(
            "acrl_sim", "sim_node", sim_params, env=env, log_path=logs and logs / "sim_node.log"
        )
        procs.append(sim)
        if monitor_hook is not None:
            monitor_hook(monitor)
        limit = timeout if timeout is not None else 60.0 + steps / 100.0
        finished = wait_until(lambda: sim.poll() is not None, limit, poll=0.05)
        for p in procs[:-1]:
            if p.poll() is not None and p.name != "acrl_sim/record":  # reported in the summary
                raise LaunchError(f"{p.name} exited with {p.poll()}:\n{p.log_tail()}")
        if not finished:
            raise LaunchError(
                f"graph did not finish {steps} steps in {limit:.0f} s "
                f"(got {monitor.counts()}, rejected {monitor.rejected or 'none'}):\n"
                f"{sim.log_tail()}"
            )
        if sim.poll() != 0:
            raise LaunchError(f"sim_node exited with {sim.poll()}:\n{sim.log_tail()}")
        wall = time.monotonic() - t0
        # the last lambda/action are in flight when the sim stops: let them land
        if full_record:  # everything the nodes sent must land in the monitor before stopping
            lockstep = sim_params.get("mode", "lockstep") == "lockstep"

            def complete() -> bool:  # free-running steps need not all have had an answer
                c = monitor.counts()
                return (
                    min(c["poses"], c["rewards"]) >= steps
                    and (c["actions"] >= steps or not lockstep)
                    and (c["lambdas"] >= steps + 1 or not with_dual)  # lambda_0 .. lambda_T
                )

            if not wait_until(complete, 30.0):
                raise LaunchError(
                    f"the monitor received {monitor.counts()} of {steps} steps "
                    f"(rejected: {monitor.rejected or 'none'})"
                )
        if record_bag is not None and not wait_until(lambda: procs[0].poll() is not None, 30.0):
            procs[0].stop()  # a clean close logs what it holds of each topic
            raise LaunchError(f"the recorder did not get all {steps} steps:\n{procs[0].log_tail()}")
    finally:
        for p in reversed(procs):
            p.stop()
        time.sleep(0.2)  # final /diagnostics from the stopped nodes
        rec = monitor.snapshot()
        times = list(monitor.pose_times)
        monitor.close()
        scratch.cleanup()
    rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
    summary = summarize(rec, task, steps)
    # what the monitor refused: broken messages, and (with a key) unauthenticated ones
    summary["rejected"] = dict(monitor.rejected)
    summary["authenticated"] = authenticate
    if record_bag is not None:
        summary["recorder"] = {"bag": str(record_bag), "exit_code": procs[0].proc.returncode}
    return GraphRun(rec, summary, wall, rate)


def add_foxglove_argument(ap: argparse.ArgumentParser, what: str) -> None:
    """``--foxglove [HOST:PORT]``: off by default, 127.0.0.1:8765 (the app's default) if bare."""
    ap.add_argument(
        "--foxglove",
        nargs="?",
        const="127.0.0.1:8765",
        default=None,
        metavar="HOST:PORT",
        help=f"{what} (default 127.0.0.1:8765)",
    )
    ap.add_argument(
        "--foxglove-public",
        action="store_true",
        help="allow a non-loopback --foxglove host (its stream has no authentication)",
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, help="policy .json (expert, distilled, recurrent)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--deterministic", action="store_true")
    ap.add_argument("--no-dual", action="store_true", help="distilled policy without monitoring")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--log-dir", default=None)
    ap.add_argument("--summary", default=None, help="write the JSON summary here")
    ap.add_argument("--record", default=None, help="also record the run into this bag folder")
    add_foxglove_argument(ap, "also serve the run to the Foxglove app")
    ap.add_argument(
        "--expect",
        choices=("expert", "distilled", "recurrent"),
        default=None,
        help="refuse a policy file of the other kind",
    )
    args = ap.parse_args(argv)
    if args.record and Path(args.record).exists():
        sys.exit(f"run_graph: error: {args.record}: exists already; not overwriting")
    if args.steps < 1:
        sys.exit("run_graph: error: --steps must be >= 1")
    try:
        run = run_graph(
            args.policy,
            args.steps,
            args.task_config,
            args.seed,
            args.deterministic,
            not args.no_dual,
            args.domain_id,
            args.log_dir,
            record_bag=args.record,
            expect_kind=args.expect,
            foxglove=args.foxglove,
            foxglove_public=args.foxglove_public,
        )
    except (ConfigError, PolicyFileError, LaunchError, ValueError) as exc:
        sys.exit(f"run_graph: error: {exc}")
    s = run.summary
    print(
        f"live graph: {s['steps']} lock-step steps in {run.wall_s:.1f} s with start-up "
        f"({run.steps_per_s:.0f} steps/s once running)"
    )
    for name, frac, c, lam in zip(
        s["regions"], s["time_fraction"], s["requirements"], s["lambda_final"], strict=True
    ):
        print(
            f"  region {name:>6}: time fraction {frac:.3f} (requirement {c:.2f}), "
            f"final lambda {lam:.3f}"
        )
    chk = s["check"]
    print(
        f"  check: steps in order {chk['steps_in_order']}, max |s' - f(s, a)| "
        f"{chk['max_dynamics_error']:.2e}, max |lambda - offline| "
        f"{chk.get('max_lambda_error', float('nan')):.2e}"
    )
    if args.summary:
        Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
        Path(args.summary).write_text(json.dumps(s, indent=2) + "\n")
        print(f"  summary: {args.summary}")


if __name__ == "__main__":
    main()
