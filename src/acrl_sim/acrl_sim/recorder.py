"""record: write the graph's topics to a bag as they arrive (ros2bag is not available here).

Subscriptions are raw: each message is written as the bytes received, logged at the sim time
of its step (see :mod:`acrl_sim.bag`), once: a message of a step already written (a lock-step
re-send, a restarted node's answers to old steps) is counted as ``repeated_<topic>`` and not
written again. Poses and actions are keyed by the step in their stamp, the arrays by their run and
step; an array of another run than the current one is a new run's only at step 0. A message
that breaks the contract (the checks the nodes apply) is dropped and counted, so bad input
injected into a run does not spoil its recording. SIGINT/SIGTERM close the bag
completely (metadata.yaml written). With ``exit_after_steps`` N it also closes and exits by
itself once it holds N steps (and lambda_0 .. lambda_N when ``expect_lambda``), so a launcher
can wait for a complete bag. The counts go to the log, and ``/diagnostics`` says how many
steps are written (``recorded_steps``): a recorder killed with SIGKILL loses at most the MCAP
chunk it was filling (1 MiB, about 1,400 steps), counted from what it had written, however far
behind the graph it was. The running policy's provenance
(``/acrl/policy_info``: kind, weights sha256, task) goes into the bag's ``custom_data``, and
into ``acrl_provenance.json`` beside the MCAP file as soon as it arrives (for ``reindex``).

    ros2run acrl_sim record --ros-args -p output:=out/run1 [-p storage:=sqlite3]
"""

from __future__ import annotations

import sys
from pathlib import Path

from rclpy.serialization import deserialize_message

from acrl_sim import bag
from acrl_sim import interfaces as itf
from acrl_sim.node_base import AcrlNode, FatalNodeError, run_node
from acrl_sim.world import ConfigError, load_task_config


class Recorder(AcrlNode):
    def __init__(self) -> None:
        super().__init__("recorder")
        output = self.param("output", "", "Bag folder to create (must not exist). Required.")
        task_path = self.param(
            "task_config", "", "Task YAML the arrays are checked against; empty: the thesis task."
        )
        storage = self.param("storage", "mcap", "mcap | sqlite3.")
        period = self.param("step_period", 0.1, "The sim's step_period, seconds.")
        self.exit_after = self.param(
            "exit_after_steps",
            0,
            "Close the bag and exit once it holds this many steps (0: never).",
        )
        self.expect_lambda = self.param(
            "expect_lambda", True, "With exit_after_steps: also wait for lambda_0 .. lambda_N."
        )
        if not output:
            raise FatalNodeError("parameter output is required (a bag folder to create)")
        if Path(output).exists():
            raise FatalNodeError(f"{output}: exists already; the recorder never overwrites")
        self.period_ns = round(period * 1e9)
        try:
            names = load_task_config(task_path).region_names
        except ConfigError as exc:
            raise FatalNodeError(str(exc)) from None
        self.label, self.m = itf.region_label(names), len(names)
        try:
            self.writer = bag.BagWriter(output, storage, self.period_ns)
        except bag.BagError as exc:
            raise FatalNodeError(str(exc)) from None
        self.output = output
        self.counts = dict.fromkeys(bag.SCHEMA, 0)
        self.last: dict[str, tuple[int, int]] = {}  # topic -> (run, step) last written
        # the run each array topic is in: a new one starts at step 0
        self.runs: dict[str, int | None] = dict.fromkeys(
            (itf.CONSTRAINT_REWARDS_TOPIC, itf.LAMBDA_TOPIC)
        )
        self.run_base = 0  # global step of the current run's step 0 (for /clock)
        for topic in bag.SCHEMA:  # a deep queue for /clock too (rclpy's own reader keeps 1)
            qos = itf.CLOCK_RECORD_QOS if topic == itf.CLOCK_TOPIC else itf.STEP_READER_QOS
            self.create_subscription(
                itf.TOPIC_TYPES[topic], topic, self._callback(topic), qos, raw=True
            )
        self.policy_info: dict[str, str] | None = None
        self.create_subscription(
            itf.String, itf.POLICY_INFO_TOPIC, self._on_policy_info, itf.LATCHED_QOS
        )
        self.get_logger().info(f"recording {', '.join(bag.SCHEMA)} to {output} ({storage})")

    def _on_policy_info(self, msg) -> None:
        """The policy's provenance goes into the bag's custom_data; a second, different one
        (a policy swapped during the recording) makes the kind ``mixed``."""
        try:
            info = itf.read_policy_info(msg)
        except itf.BadMessage as exc:
            return self.drop("policy_info", str(exc))
        if self.policy_info is not None and info != self.policy_info:
            info = {**info, "acrl.policy_kind": "mixed"}
            self.get_logger().warning("a second policy during the recording: kind 'mixed'")
        self.policy_info = info
        for key, value in info.items():
            self.writer.set_custom_data(key, value)
        # metadata.yaml is written at close; a recorder killed before that leaves this beside
        # the MCAP file, and reindex restores the provenance from it
        bag.write_provenance_sidecar(self.output, info)

    def _callback(self, topic: str):
        return lambda raw: self._receive(topic, raw)

    def _receive(self, topic: str, raw: bytes) -> None:
        name = topic.rsplit("/", 1)[-1]
        if topic == itf.CLOCK_TOPIC:
            return self._write(topic, self.run_base + bag.stamp_step(raw, self.period_ns), raw)
        try:
            key = self._check(topic, raw)
        except itf.BadMessage as exc:
            return self.drop(name, str(exc))
        if topic in self.runs and key[0] != self.runs[topic]:
            # an array of another run belongs to a new run only at its step 0 (a bag holds
            # whole runs); anything else of another run is not the graph's
            if key[1] != 0:
                return self.drop(
                    name, f"step {key[1]} of run {key[0]}, the run is {self.runs[topic]}"
                )
            self.runs[topic] = key[0]
        return self._accept(topic, key, raw)

    def _accept(self, topic: str, key: tuple[int, int], raw: bytes) -> None:
        """Write a valid message of the run unless its step is written already."""
        name = topic.rsplit("/", 1)[-1]
        last = self.last.get(topic)
        if last is None:
            new_run = True
        elif topic not in (itf.POSE_TOPIC, itf.ACTION_TOPIC):  # arrays carry their run
            new_run = key[0] != last[0]
        elif topic == itf.POSE_TOPIC:  # a pose of step 0 starts a run
            new_run = key[1] == 0 and last[1] != 0
        else:  # the action of step 0 of the run the poses started, not an old run's
            new_run = key[1] == 0 and self.counts[topic] == self.run_base != 0
        if not new_run and key[1] <= last[1]:
            return self.count(f"repeated_{name}")
        if not new_run and key[1] > last[1] + 1:
            self.count(f"gaps_{name}")  # the read of the bag names the step
            self.get_logger().error(f"{topic}: step {key[1]} after step {last[1]}")
        self.last[topic] = key
        if topic == itf.POSE_TOPIC and key[1] == 0:
            self.run_base = self.counts[topic]
        return self._write(topic, self.counts[topic], raw)

    def _write(self, topic: str, step: int, raw: bytes) -> None:
        self.writer.write(topic, step, raw)
        self.counts[topic] += 1
        if topic == itf.ACTION_TOPIC:  # a step is whole once its answer is written
            self.count("recorded_steps")
        if self.exit_after and not self.done.done() and self._complete():
            self.get_logger().info(f"recorded {self.exit_after} steps: closing")
            self.done.set_result(0)

    def _check(self, topic: str, raw: bytes) -> tuple[int, int]:
        """The (run, step) of a message (run 0 for poses and actions), or BadMessage."""
        msg = deserialize_message(raw, itf.TOPIC_TYPES[topic])
        if topic == itf.POSE_TOPIC:
            itf.read_pose(msg)
        elif topic == itf.ACTION_TOPIC:
            itf.read_action(msg)
        if topic in (itf.POSE_TOPIC, itf.ACTION_TOPIC):
            return 0, itf.read_step(msg.header.stamp, self.period_ns)
        label = msg.layout.dim[0].label if msg.layout.dim else ""
        if label != self.label:
            raise itf.BadMessage(f"label {label!r}, the task's regions are {self.label!r}")
        if topic == itf.LAMBDA_TOPIC:
            return itf.read_lambda(msg, self.m)[:2]
        return itf.read_array(msg, self.m, topic.rsplit("/", 1)[-1])[:2]

    def _complete(self) -> bool:
        n = self.exit_after
        steps = (itf.POSE_TOPIC, itf.CONSTRAINT_REWARDS_TOPIC, itf.ACTION_TOPIC, itf.CLOCK_TOPIC)
        if any(self.counts[t] < n for t in steps):
            return False
        return not self.expect_lambda or self.counts[itf.LAMBDA_TOPIC] >= n + 1

    def close(self) -> None:
        self.writer.close()
        self.get_logger().info(f"closed {self.output}: {self.counts}")


def main(args: list[str] | None = None) -> None:
    holder: list[Recorder] = []

    def factory() -> Recorder:
        holder.append(Recorder())
        return holder[0]

    try:
        code = run_node(factory, args)
    finally:
        if holder:
            holder[0].close()
    sys.exit(code)


if __name__ == "__main__":
    main()
