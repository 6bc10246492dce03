"""Reading acrl bags into :class:`Transitions`: the topics checked, every message placed by its
step (poses and actions by rank, the arrays by their run and step), runs split at step 0. The
message-by-message decoder is here; the fast MCAP path is :mod:`acrl_sim.bag.fast_mcap`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader

from acrl_sim.bag.fast_mcap import read_fast
from acrl_sim.bag.schema import (
    ACTION_TOPIC,
    DEFAULT_STEP_PERIOD_NS,
    LAMBDA_TOPIC,
    LEGACY_ARRAY_TYPE,
    POSE_TOPIC,
    REWARDS_TOPIC,
    SCHEMA,
    STEP_TOPICS,
    VALUES_TYPE,
    BagError,
    region_names,
    typestore_of,
)


@dataclass
class Transitions:
    """A bag as arrays, one row per step: ``states (N, 2)``, ``lambdas (N, m)``,
    ``actions (N, 2)``, ``rewards (N, m)``, ``next_states (N, 2)``, ``run (N,)``,
    ``step (N,)`` (step within its run) and ``done (N,)`` (last step of its run: no s')."""

    states: np.ndarray
    lambdas: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_states: np.ndarray
    run: np.ndarray
    step: np.ndarray
    done: np.ndarray
    region_labels: list[str]
    custom_data: dict[str, str] = field(default_factory=dict)  #: metadata.yaml custom_data

    def __len__(self) -> int:
        return len(self.states)


def read_bag(
    path: str | Path, num_regions: int | None = None, step_period_ns: int = DEFAULT_STEP_PERIOD_NS
) -> Transitions:
    """Decode an acrl bag into :class:`Transitions`; :class:`BagError` names what is wrong."""
    p = Path(path)
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds
        raise BagError(f"{p}: not a readable rosbag2 folder ({exc})") from None
    try:
        topics = {c.topic: c for c in reader.connections}
        needed = [POSE_TOPIC, REWARDS_TOPIC, LAMBDA_TOPIC, ACTION_TOPIC]
        missing = [t for t in needed if t not in topics]
        if missing:
            raise BagError(f"{p}: missing topic(s) {', '.join(missing)}")
        for t in needed:
            got = topics[t].msgtype
            legacy = t in (REWARDS_TOPIC, LAMBDA_TOPIC) and got == LEGACY_ARRAY_TYPE
            if got != SCHEMA[t][0] and not legacy:
                raise BagError(f"{p}: {t} has type {got}, expected {SCHEMA[t][0]}")
        if topics[REWARDS_TOPIC].msgtype != topics[LAMBDA_TOPIC].msgtype:
            raise BagError(
                f"{p}: {REWARDS_TOPIC} is {topics[REWARDS_TOPIC].msgtype} but {LAMBDA_TOPIC} "
                f"is {topics[LAMBDA_TOPIC].msgtype}"
            )
        store = typestore_of(reader.connections)  # a bag from before StepValues' tag: its own
        counts = {t: topics[t].msgcount for t in needed}
        n = counts[POSE_TOPIC]
        if n == 0:
            raise BagError(f"{p}: no poses")
        custom = dict(reader.storage.metadata.custom or {})  # metadata.yaml custom_data
        fields = read_fast(reader, topics, n, num_regions, step_period_ns, p, store)
        if fields is None:  # sqlite3, compressed or variable-size messages
            fields = _read_slow(reader, topics, n, num_regions, step_period_ns, p, store)
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - a truncated or corrupt storage file
        raise BagError(f"{p}: corrupt bag ({exc.__class__.__name__}: {exc})") from None
    finally:
        reader.close()
    states, pose_steps = fields["states"], fields["pose_steps"]
    run_start = pose_steps == 0
    if not run_start[0]:
        raise BagError(f"{p}: the first pose is not a run start (stamp step {pose_steps[0]})")
    run = np.cumsum(run_start) - 1
    step_in_run = np.arange(n) - np.flatnonzero(run_start)[run]
    if not np.array_equal(step_in_run, pose_steps):
        raise BagError(f"{p}: pose stamps are not consecutive within runs")
    starts = np.flatnonzero(run_start)
    a_steps = fields["action_steps"]
    grid = (run, step_in_run)
    run_of = np.cumsum(a_steps == 0) - 1
    actions = _place(p, ACTION_TOPIC, fields["actions"], run_of, a_steps, starts, n, grid)
    placed = {
        topic: _place_arrays(
            p, topic, fields["arrays"][topic], fields["header"], starts, n, counts, grid
        )
        for topic in (REWARDS_TOPIC, LAMBDA_TOPIC)
    }
    done = np.ones(n, dtype=bool)
    done[:-1] = run[1:] != run[:-1]
    next_states = np.empty_like(states)
    next_states[:-1] = states[1:]
    next_states[done] = np.nan
    return Transitions(
        states,
        placed[LAMBDA_TOPIC],
        actions,
        placed[REWARDS_TOPIC],
        next_states,
        run,
        step_in_run,
        done,
        fields["labels"],
        custom,
    )


def _place_arrays(
    p: Path,
    topic: str,
    data: np.ndarray,
    header: bool,
    starts: np.ndarray,
    n: int,
    counts: dict,
    grid: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """The rows of an array topic: ``data`` is its messages in log-time order, with ``[values,
    run, step]`` columns when the arrays carry their step (``header``)."""
    if not header:  # the k-th message is global step k; lambda_T may follow
        if len(data) not in ((n, n + 1) if topic == LAMBDA_TOPIC else (n,)):
            raise BagError(f"{p}: steps are incomplete, messages per topic {counts}")
        return data[:n]
    ids = data[:, -2]
    change = np.ones(len(ids), dtype=bool)  # the i-th run identity to appear is the i-th run
    change[1:] = ids[1:] != ids[:-1]
    seen: set[float] = set()
    for j, rid in enumerate(ids[change].tolist()):
        if rid in seen:
            k = int(np.flatnonzero(change)[j])
            raise BagError(f"{p}: {topic} message {k} returns to run {rid:.0f}, which had ended")
        seen.add(rid)
    steps = data[:, -1].astype(np.int64)
    return _place(p, topic, data[:, :-2], np.cumsum(change) - 1, steps, starts, n, grid)


def _place(
    p: Path,
    topic: str,
    values: np.ndarray,
    run_of: np.ndarray,
    steps: np.ndarray,
    starts: np.ndarray,
    n: int,
    grid: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """One row per step of the bag's runs (``starts``, from the poses; ``grid``: each row's
    run index and step) from messages that carry their run index ``run_of`` and step: a
    re-sent copy is read once; a copy with other values, a step outside its run and a step
    without a message fail naming the topic and the step. Messages of the step after a run's
    last pose are not rows: the multiplier after the last step (lambda_T), and a step the sim
    was killed in, whose pose it did not get out."""
    if len(steps) == n and np.array_equal(steps, grid[1]) and np.array_equal(run_of, grid[0]):
        return values  # each message at its own row, in order (every bag written here)
    lengths = np.diff(np.append(starts, n))
    if len(run_of) and run_of[-1] + 1 != len(starts):
        raise BagError(
            f"{p}: {topic} belongs to {run_of[-1] + 1} run(s), the poses to {len(starts)}"
        )
    beyond = 2 if topic == LAMBDA_TOPIC else 1  # lambda: also the one after the killed step
    limit = lengths[run_of]
    bad = (steps < 0) | (steps >= limit + beyond)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise BagError(
            f"{p}: {topic} message {k} is of step {steps[k]}, outside its run of "
            f"{lengths[run_of[k]]} steps"
        )
    rows = starts[run_of] + steps
    keep = steps < limit
    if not keep.all():
        rows, values = rows[keep], values[keep]
    if len(rows) == n and rows[0] == 0 and rows[-1] == n - 1 and np.all(np.diff(rows) == 1):
        return values  # one message per row, in order (every bag written here)
    out = np.full((n, values.shape[1]), np.nan)
    first = np.zeros(len(rows), dtype=bool)
    first[np.unique(rows, return_index=True)[1]] = True
    out[rows[first]] = values[first]
    filled = np.zeros(n, dtype=bool)
    filled[rows[first]] = True
    differ = np.flatnonzero(~first)[np.any(out[rows[~first]] != values[~first], axis=1)]

    def where(r: int) -> str:
        return f"step {r - starts[np.searchsorted(starts, r, 'right') - 1]} (global step {r})"

    if len(differ):
        raise BagError(
            f"{p}: {topic} has two messages of {where(int(rows[differ[0]]))} that differ"
        )
    if not filled.all():
        r = int(np.flatnonzero(~filled)[0])
        # the bag's last step alone: its recorder stopped mid-step (Ctrl-C), which reindex mends
        mend = f"; `ros2run acrl_sim reindex {p}` keeps the complete steps" if r == n - 1 else ""
        raise BagError(f"{p}: {topic} has no message for {where(r)}{mend}")
    return out


def _read_slow(reader, topics, n, m, step_period_ns, p, store) -> dict:
    """Decode message by message (any storage), with the bag's typestore."""
    stamped: dict[str, list[tuple[float, float, int]]] = {POSE_TOPIC: [], ACTION_TOPIC: []}
    arrays: dict[str, list[np.ndarray]] = {REWARDS_TOPIC: [], LAMBDA_TOPIC: []}
    labels: list[str] = []
    header: bool | None = None
    for conn, _, raw in reader.messages(connections=[topics[t] for t in STEP_TOPICS]):
        topic = conn.topic
        msg = store.deserialize_cdr(raw, conn.msgtype)
        if topic in (POSE_TOPIC, ACTION_TOPIC):
            st = msg.header.stamp
            step = round((st.sec * 1_000_000_000 + st.nanosec) / step_period_ns)
            xy = msg.pose.position if topic == POSE_TOPIC else msg.vector
            stamped[topic].append((xy.x, xy.y, step))
            continue
        k = len(arrays[topic])
        if conn.msgtype == VALUES_TYPE:
            values = np.asarray(msg.values, dtype=np.float64)
            if m is None:
                m = len(values)
            if len(values) != m or len(msg.names) != m:
                raise BagError(
                    f"{p}: {topic} message {k} has {len(values)} values and "
                    f"{len(msg.names)} names, the config has {m} regions"
                )
            labels = labels or list(msg.names)
            header = True
            arrays[topic].append(np.concatenate([values, [msg.run, msg.step]]))
            continue
        offset = int(msg.layout.data_offset)
        if header is None:
            header = offset == 2
        if offset != (2 if header else 0):
            raise BagError(
                f"{p}: {topic} message {k} has data_offset {offset}, unlike the first array's"
            )
        data = np.asarray(msg.data, dtype=np.float64)
        values = data[offset:]
        if m is None:
            m = len(values)
        if len(values) != m:
            raise BagError(
                f"{p}: {topic} message {k} has {len(values)} values, the config has {m} regions"
            )
        if not labels and msg.layout.dim:
            labels = region_names(msg.layout.dim[0].label)
        arrays[topic].append(np.concatenate([values, data[:offset]]))
    if len(stamped[POSE_TOPIC]) != n:  # the k-th pose (in log-time order) is global step k
        raise BagError(f"{p}: {POSE_TOPIC} has {len(stamped[POSE_TOPIC])} messages, not {n}")
    poses, acts = (np.array(stamped[t]).reshape(-1, 3) for t in (POSE_TOPIC, ACTION_TOPIC))
    return {
        "states": poses[:, :2],
        "actions": acts[:, :2],
        "pose_steps": poses[:, 2].astype(np.int64),
        "action_steps": acts[:, 2].astype(np.int64),
        "arrays": {t: np.array(v).reshape(len(v), -1) for t, v in arrays.items()},
        "header": bool(header),
        "labels": labels,
    }
