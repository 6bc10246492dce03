"""The typed per-region values (acrl_interfaces/msg/StepValues): what the nodes send, what they
refuse, and that rclpy, the bag encoder and rosbags agree on its bytes."""

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from acrl_sim import bag
from acrl_sim import interfaces as itf

PERIOD_NS = 100_000_000
NAMES = ["red", "blue"]


def test_values_round_trip_with_the_run_and_the_step_as_integers():
    run = itf.MAX_ID - 1  # the largest run identity the sim draws: exact, unlike a float's
    msg = itf.make_values([0.25, 1.0], NAMES, run, 12, PERIOD_NS)
    back = deserialize_message(serialize_message(msg), itf.StepValues)
    assert itf.read_values(back, NAMES, "rewards", PERIOD_NS) == (run, 12, [0.25, 1.0])
    assert itf.stamp_ns(back.header.stamp) == 12 * PERIOD_NS
    assert itf.read_lambda(back, NAMES, PERIOD_NS).run == run


def _broken(field: str):
    msg = itf.make_values([0.25, 1.0], NAMES, 7, 3, PERIOD_NS)
    if field == "names":
        msg.names = ["blue", "red"]
    elif field == "count":
        msg.values = [0.25]
    elif field == "finite":
        msg.values = [math.nan, 1.0]
    elif field == "stamp":
        msg.header.stamp = itf.step_stamp(4, PERIOD_NS)
    elif field == "run":
        msg.run = itf.MAX_ID
    elif field == "negative":
        msg.values = [-0.5, 1.0]
    return msg


@pytest.mark.parametrize(
    "field, reason",
    [
        ("names", r"regions \['blue', 'red'\], the task's are \['red', 'blue'\]"),
        ("count", r"1 values for the 2 regions"),
        ("finite", r"non-finite value"),
        ("stamp", r"stamp 400000000 ns is not the sim time of step 3"),
        ("run", r"run 9007199254740992 is not below 2\*\*53"),
    ],
)
def test_bad_values_are_refused_in_one_line_naming_what_is_wrong(field, reason):
    with pytest.raises(itf.BadMessage, match=rf"^rewards: {reason}") as exc:
        itf.read_values(_broken(field), NAMES, "rewards", PERIOD_NS)
    assert "\n" not in str(exc.value)


def test_a_negative_multiplier_is_refused_as_lambda_only():
    msg = _broken("negative")
    assert itf.read_values(msg, NAMES, "rewards", PERIOD_NS).values == [-0.5, 1.0]
    with pytest.raises(itf.BadMessage, match=r"^lambda: negative multiplier"):
        itf.read_lambda(msg, NAMES, PERIOD_NS)


def test_rclpy_the_bag_encoder_and_rosbags_agree_on_the_message():
    """The demo generator patches a template: rclpy must read its bytes as the message the nodes
    send, of the same size (the fast bag reader takes fields at fixed offsets), and rosbags
    (the bag readers, no ROS runtime) must decode rclpy's. Only CDR's padding bytes may differ:
    rclpy leaves them as they were in memory."""
    steps = np.array([0, 1, 2])
    runs = np.array([5, 5, 5])
    lambdas = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.05]])
    out = bag.StepEncoder(NAMES).encode(
        steps, np.ones((3, 2)), np.ones((3, 2)), lambdas, lambdas, PERIOD_NS, runs
    )
    for k in range(3):
        sent = itf.make_values(lambdas[k], NAMES, 5, k, PERIOD_NS)
        wire = serialize_message(sent)
        ours = bytes(out[bag.LAMBDA_TOPIC][k])
        assert len(ours) == len(wire)
        assert deserialize_message(ours, itf.StepValues) == sent
        decoded = bag.TYPESTORE.deserialize_cdr(wire, bag.SCHEMA[bag.LAMBDA_TOPIC][0])
        assert (decoded.run, decoded.step, list(decoded.names)) == (5, k, NAMES)
        np.testing.assert_array_equal(decoded.values, lambdas[k])
        assert itf.stamp_ns(decoded.header.stamp) == k * PERIOD_NS
