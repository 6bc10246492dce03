"""The graph's key and the step messages' tags (acrl_sim.auth), without a graph: key files,
what a tag binds, the pairing of a message with its tag, the tag's wire form, the dual
updater's state file under the key, and a node that has no key."""

import os
import subprocess

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from acrl_interfaces.msg import StepAuth
from acrl_sim import auth
from acrl_sim import interfaces as itf
from acrl_sim.launch import find_executable, graph_env, ros_args
from dual_updater.state_file import StateFile, StateFileError

PERIOD = 100_000_000


def test_key_files_are_private_regular_files_of_ours(tmp_path):
    key = auth.new_key_file(tmp_path / "k")
    assert oct(os.stat(key).st_mode & 0o777) == "0o600"
    assert len(auth.load_key(key)) == auth.KEY_BYTES
    with pytest.raises(auth.AuthError, match="exists already"):
        auth.new_key_file(key)  # never overwritten
    key.chmod(0o640)
    with pytest.raises(auth.AuthError, match="mode 0640, must be 0600"):
        auth.load_key(key)
    key.chmod(0o600)
    link = tmp_path / "link"
    link.symlink_to(key)
    with pytest.raises(auth.AuthError, match="a symlink"):
        auth.load_key(link)
    with pytest.raises(auth.AuthError, match="exists already"):
        auth.new_key_file(link)
    bad = tmp_path / "bad"
    bad.write_text("not hex\n")
    bad.chmod(0o600)
    with pytest.raises(auth.AuthError, match="not 32 bytes in hex"):
        auth.load_key(bad)
    with pytest.raises(auth.AuthError, match="no graph key"):
        env = os.environ.pop(auth.KEY_ENV, None)
        try:
            auth.load_authenticator("")
        finally:
            if env is not None:
                os.environ[auth.KEY_ENV] = env
    assert auth.load_authenticator("", authenticate=False) is None


def test_a_tag_binds_the_bytes_the_topic_the_run_and_the_step():
    a = auth.Authenticator(bytes(range(32)))
    raw = serialize_message(itf.make_pose(1.0, 2.0, itf.step_stamp(5, PERIOD)))
    tag = a.tag(itf.POSE_TOPIC, 7, 5 * PERIOD, raw)
    assert len(tag) == auth.TAG_BYTES and a.check(itf.POSE_TOPIC, 7, 5 * PERIOD, raw, tag)
    assert not a.check(itf.ACTION_TOPIC, 7, 5 * PERIOD, raw, tag)  # another topic
    assert not a.check(itf.POSE_TOPIC, 8, 5 * PERIOD, raw, tag)  # another run
    assert not a.check(itf.POSE_TOPIC, 7, 6 * PERIOD, raw, tag)  # another step
    flipped = bytearray(raw)
    flipped[-1] ^= 1
    assert not a.check(itf.POSE_TOPIC, 7, 5 * PERIOD, bytes(flipped), tag)  # other bytes
    assert not auth.Authenticator(bytes(32)).check(itf.POSE_TOPIC, 7, 5 * PERIOD, raw, tag)


@pytest.mark.parametrize("names", [[], ["dock"], ["in_disc_0", "in_disc_1", "safe"]])
def test_a_step_values_carries_its_tag_inside_bound_to_its_bytes_topic_run_and_step(names):
    """A StepValues is tagged in its own last field: rclpy reads the signed bytes as the same
    message, and only its bytes on its topic authenticate (its run and stamp are in them)."""
    a = auth.Authenticator(bytes(range(32)))
    msg = itf.make_values([0.5] * len(names), names, 2**53 - 3, 12, PERIOD)
    plain = serialize_message(msg)
    signed = auth.sign_inline(a, itf.LAMBDA_TOPIC, plain)
    got = deserialize_message(signed, itf.StepValues)
    assert (got.run, got.step, list(got.names), list(got.values)) == (
        msg.run,
        msg.step,
        names,
        [0.5] * len(names),
    )
    assert len(got.tag) == auth.TAG_BYTES
    assert auth.check_inline(a, itf.LAMBDA_TOPIC, signed) == (msg.run, "")
    assert auth.sign_inline(a, itf.LAMBDA_TOPIC, signed) == signed  # re-signing: the same
    assert auth.check_inline(a, itf.CONSTRAINT_REWARDS_TOPIC, signed)[0] is None  # replayed
    assert auth.check_inline(a, itf.LAMBDA_TOPIC, plain) == (None, "no tag")  # a plain node's
    assert auth.check_inline(auth.Authenticator(bytes(32)), itf.LAMBDA_TOPIC, signed)[0] is None
    restamped = serialize_message(itf.make_values([0.5] * len(names), names, msg.run, 13, PERIOD))
    body = auth.untagged(restamped)
    assert auth.check_inline(a, itf.LAMBDA_TOPIC, body + signed[len(body) :])[0] is None
    for at in range(4, len(signed)):  # every byte, header to tag, is covered
        flipped = bytearray(signed)
        flipped[at] ^= 0x10
        assert auth.check_inline(a, itf.LAMBDA_TOPIC, bytes(flipped))[0] is None, at
    assert auth.check_inline(a, itf.LAMBDA_TOPIC, signed + b"\0\0\0\0")[0] is None
    assert auth.with_empty_tag(signed) == auth.untagged(signed) + b"\0\0\0\0"
    assert deserialize_message(auth.with_empty_tag(signed), itf.StepValues).tag.tolist() == []
    assert auth.untagged(signed[:-1]) is None and auth.untagged(b"\0\1\0\0") is None
    with pytest.raises(ValueError, match="not a serialized StepValues"):
        auth.sign_inline(a, itf.LAMBDA_TOPIC, serialize_message(itf.make_clock(msg.header.stamp)))


def test_the_tag_message_is_built_as_rclpy_serializes_it():
    msg = StepAuth(run=2**53 - 1, tag=bytes(range(32)))
    msg.header.stamp = itf.step_stamp(123, PERIOD)
    ours = auth.encode_auth(123 * PERIOD, 2**53 - 1, bytes(range(32)))
    # rclpy leaves its padding bytes undefined: compare what both decode to
    assert auth.decode_auth(serialize_message(msg)) == auth.decode_auth(ours)
    assert auth.decode_auth(ours) == (123 * PERIOD, 2**53 - 1, bytes(range(32)))
    assert len(ours) == len(serialize_message(msg))
    assert auth.decode_auth(ours[:-1]) is None
    assert auth.cdr_stamp_ns(serialize_message(itf.make_clock(itf.step_stamp(9, PERIOD)))) == (
        9 * PERIOD
    )


def test_the_matcher_pairs_either_order_and_counts_every_forgery_once():
    a = auth.Authenticator(bytes(range(32)))
    dropped = []
    m = auth.TagMatcher(a, itf.POSE_TOPIC, lambda kind, why: dropped.append(kind))

    def pose(step, x=1.0):
        return serialize_message(itf.make_pose(x, 2.0, itf.step_stamp(step, PERIOD)))

    real0, real1 = pose(0), pose(1)
    tag0 = a.tag(itf.POSE_TOPIC, 7, 0, real0)
    tag1 = a.tag(itf.POSE_TOPIC, 7, PERIOD, real1)
    assert m.tag(0, 7, tag0) == []  # the tag first (as the writers send it) ...
    assert m.message(real0) == [(7, real0)]  # ... then its message, at once
    assert m.message(pose(1, x=9.0)) == []  # a forged message first: held
    assert m.message(real1) == []
    assert m.tag(PERIOD, 7, b"\x00" * 32) == []  # a forged tag authenticates nothing
    assert m.tag(PERIOD, 7, tag1) == [(7, real1)]  # the real one picks its message out
    assert m.message(real1) == [(7, real1)]  # a lock-step re-send authenticates again
    assert m.tag(PERIOD, 7, tag1) == []  # and its tag again is no forgery
    assert m.tag(PERIOD, 8, tag1) == []  # a real tag claimed for another run
    assert dropped == []  # nothing is judged before it can no longer authenticate
    assert m.message(real0) == []  # an earlier step, once a later one authenticated
    real2 = pose(2)
    assert m.tag(2 * PERIOD, 7, a.tag(itf.POSE_TOPIC, 7, 2 * PERIOD, real2)) == []
    assert m.message(real2) == [(7, real2)]  # settles everything earlier:
    assert sorted(dropped) == ["unauthenticated"] * 2 + ["unmatched_tag"] * 2
    dropped.clear()
    m.flush()
    assert dropped == []  # step 2's tag was used
    # a flood is capped per stamp and in stamps, each dropped message counted once
    dropped.clear()
    for i in range(auth.MAX_PER_STAMP + 3):
        m.message(pose(3, x=float(i)))
    assert dropped == ["unauthenticated"] * 3
    m.flush()
    assert len(dropped) == auth.MAX_PER_STAMP + 3


def test_the_state_file_carries_a_mac_under_the_graph_key(tmp_path):
    """A record without the key's MAC, with another key's, or forged with a valid CRC is
    refused in one line; a good one restores exactly."""
    key, other = auth.Authenticator(bytes(range(32))), auth.Authenticator(bytes(32))
    lam, acc = np.array([0.5, 0.25]), np.array([1.0, -2.0])
    StateFile(tmp_path, 3, key.mac).save(11, lam, acc)
    step, lam2, acc2 = StateFile(tmp_path, 3, key.mac).load(2)
    assert step == 11 and lam2.tolist() == lam.tolist() and acc2.tolist() == acc.tolist()
    with pytest.raises(StateFileError, match="fails its MAC"):
        StateFile(tmp_path, 3, other.mac).load(2)
    with pytest.raises(StateFileError, match=r"carries a MAC \(pass key_file\)"):
        StateFile(tmp_path, 3).load(2)
    StateFile(tmp_path, 4).save(11, lam, acc)  # written without a key
    with pytest.raises(StateFileError, match="has no MAC of the graph's key"):
        StateFile(tmp_path, 4, key.mac).load(2)
    raw = bytearray((tmp_path / "3.state").read_bytes())
    raw[28:36] = np.array([7.0]).astype("<f8").tobytes()  # a forged lambda ...
    import struct
    import zlib

    size = len(raw) - 32
    raw[size - 4 : size] = struct.pack("<I", zlib.crc32(bytes(raw[: size - 4])))  # ... CRC ok
    (tmp_path / "3.state").write_bytes(bytes(raw))
    with pytest.raises(StateFileError, match="fails its MAC"):
        StateFile(tmp_path, 3, key.mac).load(2)


@pytest.mark.graph
def test_a_node_without_a_key_exits_with_one_line_and_authenticate_false_runs(installed, tmp_path):
    env = graph_env(229)
    env.pop(auth.KEY_ENV, None)
    cmd = [str(find_executable("dual_updater", "dual_updater_node"))]
    out = subprocess.run(cmd + ros_args(), env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines()[-1].startswith("error: no graph key: pass key_file")
    loose = auth.new_key_file(tmp_path / "loose")
    loose.chmod(0o644)
    out = subprocess.run(
        cmd + ros_args({"key_file": str(loose)}),
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "must be 0600" in out.stderr.strip().splitlines()[-1]
    proc = subprocess.Popen(
        cmd + ros_args({"authenticate": False}),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        for line in proc.stdout:
            if "authentication off" in line:
                break
        assert proc.poll() is None  # it runs, and said so
    finally:
        proc.terminate()
        proc.wait(10)
