"""record: write the graph's topics to a bag as they arrive (ros2bag is not available here).

Subscriptions are raw: each message is written as the bytes received (the values with their
tag emptied, so a bag is the same under any key), logged at the sim time of its step (see
:mod:`acrl_sim.bag`), once: a message of a step already written (a lock-step
re-send, a restarted node's answers to old steps) is counted as ``repeated_<topic>`` and not
written again. Poses are keyed by the step in their stamp, the arrays by their run and step; an
array of another run than the current one is a new run's only at step 0. Actions carry no run:
an action is written once the pose it answers is (:class:`ActionPlacer`). A message
that breaks the contract (the checks the nodes apply) is dropped and counted, so bad input
injected into a run does not spoil its recording. ``/clock`` carries no tag (no acrl node
reads it), so it is not read: each written pose writes its step's clock, the pose's stamp.
SIGINT/SIGTERM close the bag
completely (metadata.yaml written). With ``exit_after_steps`` N it also closes and exits by
itself once it holds N steps (and lambda_0 .. lambda_N when ``expect_lambda``), so a launcher
can wait for a complete bag. The counts go to the log, and ``/diagnostics`` says how many
steps are written (``recorded_steps``): a recorder killed with SIGKILL loses at most the MCAP
chunk it was filling (1 MiB, about 1,400 steps), counted from what it had written, however far
behind the graph it was. The running policy's provenance
(``/acrl/policy_info``: kind, weights sha256, task) goes into the bag's ``custom_data``, and
into ``acrl_provenance.json`` beside the MCAP file as soon as it arrives (for ``reindex``).

    ros2run acrl_sim record --ros-args -p output:=out/run1 [-p storage:=sqlite3] \
        [-p compression:=lz4|zstd]
"""

from __future__ import annotations

import sys
from collections import deque
from pathlib import Path
from typing import NamedTuple

from rclpy.serialization import deserialize_message

from acrl_sim import auth as au
from acrl_sim import bag
from acrl_sim import interfaces as itf
from acrl_sim.node_base import AcrlNode, FatalNodeError, run_node
from acrl_sim.start_gate import StartGate
from acrl_sim.world import ConfigError, load_task_config


class Placed(NamedTuple):
    """What became of an action: ``write`` at ``index`` (the global step of the pose it
    answers), ``repeated``, ``gap`` (written, steps after ``last`` are missing) or
    ``unanswered`` (its pose is not in the bag)."""

    what: str
    step: int
    raw: bytes = b""
    index: int = -1
    last: int = -1


class ActionPlacer:
    """Which recorded pose each action answers (rclpy-free; the recorder feeds it).

    An action carries its step, not its run, and comes on its own reader: the answer to a new
    run's pose 0 can be taken before that pose. (In CI a restarted sim's first 1,302 answers
    were counted as repeats of the old run's and its later ones written as the old run's.) So
    an action is written only once the pose it answers is recorded, in the order the actions
    came. An action of step 0 when the run's action 0 is written already is either a repeat
    (a lock-step re-send, a restarted policy answering the sim's history) or the first answer
    of a run whose pose 0 is not here yet. It waits, and every action after it, until the poses
    tell which:

    - a new run's pose 0: it is that run's first answer. Actions waiting before it answer poses
      of the old run that the bag does not hold (the step the sim was killed in): unanswered.
    - a pose of the current run two or more steps past the run's last written answer: the
      current run goes on, and it was a repeat. (A sim sends pose k + 1 only once it has
      answer k, and a run's answers come before the next run's, so the old run's last pose is
      at most one step past its last answer.)
    - no more poses (:meth:`end`): a repeat.
    """

    def __init__(self) -> None:
        self.waiting: deque[tuple[int, bytes]] = deque()
        self.base = 0  # global step of the current run's pose 0
        self.first = 0  # global step of the current run's first recorded pose
        self.poses = 0  # poses recorded, all runs
        self.last: int | None = None  # step of the current run's last written answer

    def action(self, step: int, raw: bytes) -> list[Placed]:
        self.waiting.append((step, raw))
        return self._drain()

    def pose(self, step: int, new_run: bool) -> list[Placed]:
        """A pose recorded (not a repeat) of ``step``; ``new_run`` when it starts a run."""
        out: list[Placed] = []
        if new_run and self.poses:
            while self.waiting and self.waiting[0][0] != 0:
                out.append(self._stale(*self.waiting.popleft()))
            self.last = None
        if new_run:
            self.base, self.first = self.poses - step, self.poses
        self.poses += 1
        if self._held() and step >= self.last + 2:
            out.append(Placed("repeated", *self.waiting.popleft()))
        return out + self._drain()

    def end(self) -> list[Placed]:
        """No more poses will be recorded: what waits is placed or counted."""
        out: list[Placed] = []
        while self.waiting:
            if self._held():
                out.append(Placed("repeated", *self.waiting.popleft()))
            out += self._drain()
            if self.waiting and not self._held():
                out.append(self._stale(*self.waiting.popleft()))
        return out

    def _held(self) -> bool:
        return bool(self.waiting) and self.waiting[0][0] == 0 and self.last is not None

    def _stale(self, step: int, raw: bytes) -> Placed:
        old = self.last is not None and step <= self.last
        return Placed("repeated" if old else "unanswered", step, raw)

    def _drain(self) -> list[Placed]:
        out: list[Placed] = []
        while self.waiting and not self._held():
            step, raw = self.waiting[0]
            last = -1 if self.last is None else self.last
            if step <= last:
                out.append(Placed("repeated", step, raw))
            elif self.base + step < self.first:
                out.append(Placed("unanswered", step, raw))  # before the bag's first pose
            elif self.base + step >= self.poses:
                break  # its pose is not here yet
            else:
                what = "gap" if step > last + 1 else "write"
                out.append(Placed(what, step, raw, self.base + step, last))
                self.last = step
            self.waiting.popleft()
        return out


class Recorder(AcrlNode):
    def __init__(self) -> None:
        super().__init__("recorder")
        output = self.param("output", "", "Bag folder to create (must not exist). Required.")
        task_path = self.param(
            "task_config", "", "Task YAML the arrays are checked against; empty: the thesis task."
        )
        storage = self.param("storage", "mcap", "mcap | sqlite3.")
        compression = self.param(
            "compression",
            "",
            f"MCAP chunk compression: none | lz4 | zstd ('': {bag.DEFAULT_COMPRESSION}).",
        )
        period = self.param("step_period", 0.1, "The sim's step_period, seconds.")
        self.exit_after = self.param(
            "exit_after_steps",
            0,
            "Close the bag and exit once it holds this many steps (0: never).",
        )
        self.expect_lambda = self.param(
            "expect_lambda",
            True,
            "A dual updater runs: hear it before step 0 (/acrl/ready); with exit_after_steps, "
            "also wait for lambda_0 .. lambda_N.",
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
        self.names = names
        try:
            self.writer = bag.BagWriter(
                output, storage, self.period_ns, compression=compression or None
            )
        except bag.BagError as exc:
            raise FatalNodeError(str(exc)) from None
        self.output = output
        self.counts = dict.fromkeys(bag.SCHEMA, 0)
        self.last: dict[str, tuple[int, int]] = {}  # topic -> (run, step) last written
        # the run each array topic is in: a new one starts at step 0
        self.runs: dict[str, int | None] = dict.fromkeys(
            (itf.CONSTRAINT_REWARDS_TOPIC, itf.LAMBDA_TOPIC)
        )
        self.answers = ActionPlacer()
        readers = {
            topic: self.create_step_subscription(
                itf.TOPIC_TYPES[topic], topic, self._callback(topic), raw=True
            )
            for topic in bag.SCHEMA
            if topic != itf.CLOCK_TOPIC  # written from the poses
        }
        # whether every message in the bag was checked against the graph's key
        self.writer.set_custom_data(
            bag.AUTHENTICATED_KEY, "true" if self.authenticator is not None else "false"
        )
        if not self.expect_lambda:
            readers.pop(itf.LAMBDA_TOPIC)
        self.gate = StartGate(self, readers)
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
        try:
            key = self._check(topic, raw)
        except itf.BadMessage as exc:
            return self.drop(name, str(exc))
        if topic == itf.ACTION_TOPIC:
            return self._place(self.answers.action(key[1], raw))
        if topic in self.runs:  # the bag keeps no tags: its values are those of any key
            raw = au.with_empty_tag(raw)
            if raw is None:
                return self.drop(name, "a StepValues whose tag field is not its last")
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
        """Write a valid pose or array of the run unless its step is written already."""
        name = topic.rsplit("/", 1)[-1]
        last = self.last.get(topic)
        if last is None:
            new_run = True
        elif topic != itf.POSE_TOPIC:  # arrays carry their run
            new_run = key[0] != last[0]
        else:  # a pose of step 0 starts a run
            new_run = key[1] == 0 and last[1] != 0
        if not new_run and key[1] <= last[1]:
            return self.count(f"repeated_{name}")
        if not new_run and key[1] > last[1] + 1:
            self._gap(topic, key[1], last[1])
        self.last[topic] = key
        at = self.counts[topic]
        self._write(topic, at, raw)
        if topic == itf.POSE_TOPIC:
            self._write(itf.CLOCK_TOPIC, at, _CDR_LE + raw[4:12])  # the Clock of its stamp
            self._place(self.answers.pose(key[1], new_run))
            if self.counts[topic] == self.exit_after:  # the last pose this bag will hold
                self._place(self.answers.end())

    def _gap(self, topic: str, step: int, last: int) -> None:
        self.count(f"gaps_{topic.rsplit('/', 1)[-1]}")  # the read of the bag names the step
        self.get_logger().error(f"{topic}: step {step} after step {last}")

    def _place(self, placed: list[Placed]) -> None:
        """Write or count the actions the placer is done with."""
        for p in placed:
            if p.what in ("write", "gap"):
                if p.what == "gap":
                    self._gap(itf.ACTION_TOPIC, p.step, p.last)
                self._write(itf.ACTION_TOPIC, p.index, p.raw)
            else:
                self.count(f"{p.what}_action")
                if p.what == "unanswered":
                    self.get_logger().info(
                        f"action of step {p.step}: the bag has no pose it answers (a step the sim "
                        "was killed in)",
                        throttle_duration_sec=1.0,
                    )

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
        if topic == itf.LAMBDA_TOPIC:
            return itf.read_lambda(msg, self.names, self.period_ns)[:2]
        return itf.read_values(msg, self.names, "constraint_rewards", self.period_ns)[:2]

    def _complete(self) -> bool:
        n = self.exit_after
        steps = (itf.POSE_TOPIC, itf.CONSTRAINT_REWARDS_TOPIC, itf.ACTION_TOPIC, itf.CLOCK_TOPIC)
        if any(self.counts[t] < n for t in steps):
            return False
        return not self.expect_lambda or self.counts[itf.LAMBDA_TOPIC] >= n + 1

    def close(self) -> None:
        self._place(self.answers.end())
        self.writer.close()
        self.get_logger().info(f"closed {self.output}: {self.counts}")


#: the encapsulation header of little-endian CDR (a Clock is it and a Time: sec, nanosec)
_CDR_LE = b"\x00\x01\x00\x00"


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
