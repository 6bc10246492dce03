"""A foreign process on the graph's domain, without its key, forging every step topic
(``tests/attacker.py``): the run, its bag and its length are those of the same seeded run
without it, and every forged message is counted."""

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from acrl_sim.auth import KEY_ENV
from acrl_sim.bag import AUTHENTICATED_KEY, read_bag
from acrl_sim.launch import LaunchError, graph_env
from gail_trainer.pipeline.run_graph import run_graph

pytestmark = pytest.mark.graph

PERIOD_NS = 100_000_000
#: the attacker forges steps [FIRST, LAST) of a STEPS-step run. It is a Python process racing
#: the graph, so under load it falls behind; it must be done before the run ends, or what it
#: sends after the graph stopped is not counted (LAST 1300 failed so, beside the test suite:
#: 961 of 1,280 forged actions sent, 2,459 forged poses against 2,425 counted)
STEPS, FIRST, LAST = 1500, 20, 700
ATTACKER = Path(__file__).with_name("attacker.py")


def _attacker(domain: int, log: Path) -> subprocess.Popen:
    env = graph_env(domain)
    env.pop(KEY_ENV, None)  # it does not have the key
    proc = subprocess.Popen(
        [sys.executable, str(ATTACKER), str(FIRST), str(LAST), str(PERIOD_NS)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=open(log, "wb"),  # noqa: SIM115 - closed with the process
        text=True,
    )
    assert proc.stdout.readline().strip() == "ready", log.read_text()
    return proc


def _sent(proc: subprocess.Popen) -> dict:
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    return json.loads(out.strip().splitlines()[-1])


def test_a_foreign_process_forging_every_step_topic_changes_nothing_and_is_counted(
    installed, random_expert, domain_id, tmp_path
):
    clean = run_graph(
        random_expert, STEPS, seed=3, domain_id=domain_id, record_bag=tmp_path / "clean"
    )
    attacker = _attacker(domain_id, tmp_path / "attacker.log")
    try:
        attacked = run_graph(
            random_expert,
            STEPS,
            seed=3,
            domain_id=domain_id,
            record_bag=tmp_path / "attacked",
            log_dir=tmp_path / "logs",
        )
    finally:
        sent = _sent(attacker)
    # it did attack, on every topic, over the steps it aimed at
    # (a step or two a side: it races the graph, and a message that missed its reader
    # was never sent as far as the graph is concerned; what it counts is what it published)
    n = LAST - FIRST
    assert sent["data"]["action"] >= n * 0.9, sent
    assert sent["data"]["constraint_rewards"] >= n * 0.9, sent  # and the hijack
    assert sent["data"]["pose"] >= 2 * n * 0.9, sent  # at step 0, and moved on a step
    assert sent["data"]["lambda"] >= 2 * n * 0.9, sent  # forged, and replayed
    # the recorded bag equals, array for array, the run without the attacker
    a, b = read_bag(tmp_path / "clean"), read_bag(tmp_path / "attacked")
    for name in ("states", "lambdas", "actions", "rewards", "next_states", "step", "done"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert len(b) == STEPS and b.custom_data[AUTHENTICATED_KEY] == "true"
    assert clean.summary["steps"] == attacked.summary["steps"] == STEPS
    # every forged message and every forged or misplaced tag is counted, exactly (the rewards
    # and lambda carry their tags inside: no tags of their own to count)
    rejected = attacked.summary["rejected"]
    for name in ("pose", "constraint_rewards", "lambda", "action"):
        assert rejected.get(f"unauthenticated_{name}", 0) == sent["data"][name], (name, rejected)
        tags = sent["tags"].get(name, 0)
        assert rejected.get(f"unmatched_tag_{name}", 0) == tags, (name, rejected)
    assert set(sent["tags"]) == {"pose", "action"}, sent
    assert not clean.summary["rejected"]
    # and each node dropped what was aimed at it (its /diagnostics counters)
    diag = attacked.summary["diagnostics"]
    assert diag["sim_node"].get("dropped_unauthenticated_action", 0) > 0, diag
    assert diag["policy_node"].get("dropped_unauthenticated_pose", 0) > 0, diag
    assert diag["policy_node"].get("dropped_unauthenticated_lambda", 0) > 0, diag
    dual = diag["dual_updater_node"]
    assert dual.get("dropped_unauthenticated_constraint_rewards", 0) > 0, diag
    assert "run_starts" not in dual, dual  # the hijack did not start a run
    # the nodes logged one line per kind, not one per message
    log = (tmp_path / "logs" / "sim_node.log").read_text()
    assert log.count("dropped unauthenticated_action message") == 1


def test_without_authentication_the_same_attacker_takes_the_run_over(
    installed, random_expert, domain_id, tmp_path
):
    """The control: what the tags stop. With authentication off, forged messages are
    accepted and the run is no longer the clean one."""
    clean = run_graph(random_expert, 400, seed=3, domain_id=domain_id, authenticate=False)
    attacker = _attacker(domain_id, tmp_path / "attacker.log")
    try:
        attacked = run_graph(
            random_expert, 400, seed=3, domain_id=domain_id, authenticate=False, timeout=60
        )
        a, b = clean.recording.arrays(), attacked.recording.arrays()
        taken_over = not np.array_equal(a["poses"], b["poses"])
    except LaunchError:  # the hijack stalled it
        taken_over = True
    finally:
        sent = _sent(attacker)
    assert sent["data"]["action"] > 0 and taken_over
