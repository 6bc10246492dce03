"""record: write the graph's topics to a bag as they arrive (ros2bag is not available here).

Subscriptions are raw (no deserialisation): each message is written as received, logged at the
sim time of its step (see :mod:`acrl_sim.bag`). A pose or action re-sent by the lock-step
protocol (same stamp as the previous one) is recorded once. SIGINT/SIGTERM close the bag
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

from acrl_sim import bag
from acrl_sim import interfaces as itf
from acrl_sim.node_base import AcrlNode, FatalNodeError, run_node


class Recorder(AcrlNode):
    def __init__(self) -> None:
        super().__init__("recorder")
        output = self.param("output", "", "Bag folder to create (must not exist). Required.")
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
            self.writer = bag.BagWriter(output, storage, self.period_ns)
        except bag.BagError as exc:
            raise FatalNodeError(str(exc)) from None
        self.output = output
        self.counts = dict.fromkeys(bag.SCHEMA, 0)
        self.last_stamp: dict[str, bytes] = {}
        self.run_base = 0  # global step of the current run's step 0 (for /clock)
        for topic in bag.SCHEMA:  # a deep queue for /clock too (rclpy's own reader keeps 1)
            qos = itf.CLOCK_RECORD_QOS if topic == itf.CLOCK_TOPIC else itf.STEP_QOS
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
        stamped = topic in (itf.POSE_TOPIC, itf.ACTION_TOPIC)

        def on_message(raw: bytes) -> None:
            if stamped:
                stamp = bytes(raw[4:12])
                if self.last_stamp.get(topic) == stamp:
                    self.count(f"repeated_{topic.rsplit('/', 1)[-1]}")
                    return
                self.last_stamp[topic] = stamp
                if topic == itf.POSE_TOPIC and bag.stamp_step(raw, self.period_ns) == 0:
                    self.run_base = self.counts[topic]
            if topic == itf.CLOCK_TOPIC:
                step = self.run_base + bag.stamp_step(raw, self.period_ns)
            else:
                step = self.counts[topic]
            self.writer.write(topic, step, raw)
            self.counts[topic] += 1
            if topic == itf.ACTION_TOPIC:  # a step is whole once its answer is written
                self.count("recorded_steps")
            if self.exit_after and not self.done.done() and self._complete():
                self.get_logger().info(f"recorded {self.exit_after} steps: closing")
                self.done.set_result(0)

        return on_message

    def _complete(self) -> bool:
        n = self.exit_after
        steps = (itf.POSE_TOPIC, itf.CONSTRAINT_REWARDS_TOPIC, itf.ACTION_TOPIC)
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
