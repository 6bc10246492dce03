"""Lock-step rate of the project's graph against a bare rclpy 3-process ring, in one run.

The ring is the least a 3-process lock-step loop can do: A -> B -> C -> A, each hop one
std_msgs/Int64 on the same reliable QoS, the next message sent when the previous returned
(3 hops a step). The graph moves five messages a step (rewards, pose, /clock, lambda, action),
and, authenticated, the pose's and the action's tags on their ``/auth`` topics (the rewards
and lambda carry theirs inside; /clock carries none);
its critical path is sim -> policy -> sim, the dual updater sending lambda one step ahead. The
ring is measured with both rclpy executors; the graph's nodes use EventsExecutor. The graph's
rate is the one sim_node logs between step 0 and its last step (no monitor attached).

    python bench/graph_rate.py [--steps 5000] [--rounds 2]
Goals: graph / bare ring (same executor) >= 0.5; the graph with authenticated step messages
(acrl_sim.auth, the default) / the same graph with ``authenticate:=false`` >= 0.9; with the
Foxglove bridge / without >= 0.95.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RING = ["ring_a", "ring_b", "ring_c"]


def ring_node(name: str, steps: int, executor_kind: str) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Int64

    from acrl_sim.interfaces import STEP_QOS

    rclpy.init()
    node = rclpy.create_node(name)
    i = RING.index(name)
    pub = node.create_publisher(Int64, f"/ring/hop_{i}", STEP_QOS)
    state = {"k": 0, "t0": 0.0}

    def on_msg(msg: Int64) -> None:
        if name != "ring_a":
            pub.publish(msg)
            return
        state["k"] = msg.data + 1
        if state["k"] == 1:
            state["t0"] = time.perf_counter()
        if state["k"] <= steps:
            pub.publish(Int64(data=state["k"]))
        else:
            rate = (steps - 1) / (time.perf_counter() - state["t0"])
            print(f"RATE {rate:.1f}", flush=True)
            state["done"] = True

    node.create_subscription(Int64, f"/ring/hop_{(i - 1) % 3}", on_msg, STEP_QOS)
    if executor_kind == "events":
        from rclpy.experimental import EventsExecutor

        ex = EventsExecutor()
    else:
        ex = SingleThreadedExecutor()
    ex.add_node(node)
    started = name != "ring_a"
    end = time.monotonic() + 60 + steps / 100
    from rclpy.executors import ExternalShutdownException

    while rclpy.ok() and not state.get("done") and time.monotonic() < end:
        if (
            not started
            and pub.get_subscription_count() >= 1
            and node.count_publishers(f"/ring/hop_{(i - 1) % 3}") >= 1
        ):
            time.sleep(0.5)  # let the whole ring match
            started = True
            pub.publish(Int64(data=0))
        try:
            ex.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:  # terminated by the bench once A is done
            break
    node.destroy_node()
    rclpy.try_shutdown()


def bare_ring(steps: int, executor_kind: str, domain: int) -> float:
    from acrl_sim.launch import graph_env

    env = graph_env(domain)
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--ring-node",
                n,
                "--steps",
                str(steps),
                "--executor",
                executor_kind,
            ],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        for n in reversed(RING)
    ]
    out = procs[-1].communicate(timeout=120 + steps / 100)[0]
    for p in procs[:-1]:
        p.terminate()
        p.wait()
    rates = [float(line.split()[1]) for line in out.splitlines() if line.startswith("RATE")]
    if not rates:
        raise RuntimeError(f"ring produced no rate ({executor_kind}): {out!r}")
    return rates[0]


def start_viewer(env, d: str):
    """foxglove_bridge on a free port, and a client subscribed to all its channels."""
    from acrl_sim.foxglove_client import FoxgloveClient, start_bridge
    from acrl_sim.launch import wait_until

    log = Path(d, "bridge.log")
    bridge, url = start_bridge(env, log)
    client = FoxgloveClient(url)
    if not wait_until(lambda: log.read_text().count("subscribed to") >= 5, 30):
        raise RuntimeError(f"the client did not subscribe: {bridge.log_tail()}")
    return bridge, client


def project_graph(
    steps: int, domain: int, bridge: bool = False, authenticate: bool = True
) -> float:
    """The three nodes (no monitor), with the Foxglove bridge and a client if ``bridge``, their
    step messages authenticated with a key of their own unless ``authenticate`` is off: the
    rate the sim logs between step 0 and the end."""
    import re

    from acrl_policy.policy_file import save_policy
    from acrl_policy.untrained import random_policy
    from acrl_sim.auth import KEY_ENV, new_key_file
    from acrl_sim.launch import NodeProcess, graph_env, wait_until

    with tempfile.TemporaryDirectory() as d:
        key = str(new_key_file(os.path.join(d, "graph.key"))) if authenticate else None
        env = graph_env(domain, key_file=key)
        if not authenticate:
            env.pop(KEY_ENV, None)
        auth = {} if authenticate else {"authenticate": False}
        viewer = start_viewer(env, d) if bridge else None
        pol = save_policy(random_policy(["red", "blue"], seed=1), os.path.join(d, "p.json"))
        dual = NodeProcess("dual_updater", "dual_updater_node", auth, env=env)
        policy = NodeProcess(
            "acrl_policy", "policy_node", {"policy_file": str(pol), **auth}, env=env
        )
        sim = NodeProcess(
            "acrl_sim",
            "sim_node",
            {"max_steps": steps, "seed": 1, "wait_pose_subscribers": 1 + int(bridge), **auth},
            env=env,
            log_path=os.path.join(d, "sim.log"),
        )
        try:
            sim.wait(timeout=120 + steps / 100)
        finally:
            for p in (sim, policy, dual):
                p.stop()
            if viewer is not None:  # the bridge may still be serving the last steps
                wait_until(lambda: len(viewer[1].raw("/acrl/pose")) >= steps, 30)
                received = len(viewer[1].raw("/acrl/pose"))
                viewer[1].close()
                viewer[0].stop()
        log = Path(d, "sim.log").read_text()
        if viewer is not None and received < steps:
            raise RuntimeError(f"the client received {received} of {steps} poses")
    m = re.search(r"done after (\d+) steps .* ([0-9.]+) steps/s", log)
    if not m or int(m.group(1)) != steps:
        raise RuntimeError(f"graph did not finish: {log[-500:]}")
    return float(m.group(2))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--ring-node", choices=RING)
    ap.add_argument("--executor", default="events")
    args = ap.parse_args()
    if args.ring_node:
        ring_node(args.ring_node, args.steps, args.executor)
        return
    results: dict[str, list[float]] = {
        "graph": [],
        "graph_open": [],
        "graph_bridge": [],
        "ring_events": [],
        "ring_single": [],
    }
    for r in range(args.rounds):  # interleaved, so drift of the machine hits all alike
        results["ring_events"].append(bare_ring(args.steps, "events", 150 + r))
        results["ring_single"].append(bare_ring(args.steps, "single", 160 + r))
        results["graph"].append(project_graph(args.steps, 170 + r))
        results["graph_open"].append(project_graph(args.steps, 190 + r, authenticate=False))
        results["graph_bridge"].append(project_graph(args.steps, 180 + r, bridge=True))
    best = {k: max(v) for k, v in results.items()}
    print(f"lock-step steps/s over {args.steps} steps, best of {args.rounds} rounds")
    print(f"  bare ring, SingleThreadedExecutor : {best['ring_single']:8.0f}")
    print(f"  bare ring, EventsExecutor         : {best['ring_events']:8.0f}")
    print(f"  acrl graph (sim, dual, policy)    : {best['graph']:8.0f}   authenticated")
    print(f"  acrl graph, authentication off    : {best['graph_open']:8.0f}")
    print(
        f"  ratio graph / ring (events)       : {best['graph'] / best['ring_events']:8.2f}"
        "   goal >= 0.5"
    )
    print(f"  ratio graph off / ring (events)   : {best['graph_open'] / best['ring_events']:8.2f}")
    print(f"  ratio graph / ring (single)       : {best['graph'] / best['ring_single']:8.2f}")
    print(f"  acrl graph + foxglove_bridge      : {best['graph_bridge']:8.0f}")
    print(
        f"  graph with the Foxglove bridge / without: "
        f"{best['graph_bridge'] / best['graph']:.3f}   goal >= 0.95"
    )
    print(
        f"graph with authentication / without: {best['graph'] / best['graph_open']:.3f}"
        "   goal >= 0.9"
    )


if __name__ == "__main__":
    main()
