"""Where an authenticated step message's time goes, in one process: the Python work that
authentication adds to a message against the work every message costs anyway (building,
serializing and deserializing it). For a standard message (a PoseStamped) that is tagging it,
building and reading its StepAuth, pairing and checking it; for a StepValues, which carries
its tag inside, setting and checking the tag. Per-DDS-message costs (a standard message's
second message on ``<topic>/auth``: its publish, its transport, its reader's callback) are
what ``bench/graph_rate.py`` measures whole.

    python bench/auth_cost.py [--n 20000]
"""

from __future__ import annotations

import argparse
import timeit


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    n = ap.parse_args().n

    from rclpy.serialization import deserialize_message, serialize_message

    from acrl_sim import auth
    from acrl_sim import interfaces as itf

    period = 100_000_000
    a = auth.Authenticator(bytes(range(32)))
    msg = itf.make_pose(1.0, 2.0, itf.step_stamp(5, period))
    raw = serialize_message(msg)
    tag = a.tag(itf.POSE_TOPIC, 7, 5 * period, raw)
    wire = auth.encode_auth(5 * period, 7, tag)
    dropped: list[str] = []
    matcher = auth.TagMatcher(a, itf.POSE_TOPIC, lambda kind, why: dropped.append(kind))
    steps = []  # a run's poses and tags, one step after another
    for t in range(n):
        r = serialize_message(itf.make_pose(1.0, 2.0, itf.step_stamp(t, period)))
        steps.append((t * period, r, a.tag(itf.POSE_TOPIC, 7, t * period, r)))
    it = iter(steps)

    def pair() -> None:  # the tag, then its message, as a writer sends them
        stamp, r, g = next(it)
        matcher.tag(stamp, 7, g)
        if matcher.message(r) != [(7, r)]:
            raise RuntimeError(f"step {stamp // period} did not authenticate")

    def us(fn) -> float:
        return timeit.timeit(fn, number=n) / n * 1e6

    base = {
        "build the message": us(lambda: itf.make_pose(1.0, 2.0, itf.step_stamp(5, period))),
        "serialize": us(lambda: serialize_message(msg)),
        "deserialize": us(lambda: deserialize_message(raw, itf.PoseStamped)),
    }
    added = {
        "HMAC-SHA256 tag (writer)": us(lambda: a.tag(itf.POSE_TOPIC, 7, 5 * period, raw)),
        "StepAuth encode (writer)": us(lambda: auth.encode_auth(5 * period, 7, tag)),
        "StepAuth decode (reader)": us(lambda: auth.decode_auth(wire)),
        "pair and check (reader)": us(pair),
    }
    if dropped:
        raise RuntimeError(f"dropped {len(dropped)} real messages")
    print(f"per message (PoseStamped, {len(raw)} bytes, tag on /auth), µs, mean of {n}")
    for k, v in {**base, **added}.items():
        print(f"  {k:28s} {v:7.2f}")
    b, x = sum(base.values()), sum(added.values())

    names = ["in_disc_0", "in_disc_1"]
    values = itf.make_values([1.0, 0.0], names, 7, 5, period)
    plain = serialize_message(values)
    signed = auth.sign_inline(a, itf.LAMBDA_TOPIC, plain)
    if auth.check_inline(a, itf.LAMBDA_TOPIC, signed) != (7, ""):
        raise RuntimeError("a signed StepValues did not authenticate")
    base_v = {
        "build the message": us(lambda: itf.make_values([1.0, 0.0], names, 7, 5, period)),
        "serialize": us(lambda: serialize_message(values)),
        "deserialize": us(lambda: deserialize_message(signed, itf.StepValues)),
    }
    added_v = {
        "set the tag (writer)": us(lambda: auth.sign_inline(a, itf.LAMBDA_TOPIC, plain)),
        "check the tag (reader)": us(lambda: auth.check_inline(a, itf.LAMBDA_TOPIC, signed)),
    }
    print(f"per message (StepValues, {len(signed)} bytes, tag inside), µs, mean of {n}")
    for k, v in {**base_v, **added_v}.items():
        print(f"  {k:28s} {v:7.2f}")
    bv, xv = sum(base_v.values()), sum(added_v.values())
    print(
        f"auth: {x:.1f} µs of Python work per message with its tag on /auth, {x / b:.2f}x a "
        f"message's own {b:.1f} µs; {xv:.1f} µs with its tag inside, {xv / bv:.2f}x its own "
        f"{bv:.1f} µs"
    )


if __name__ == "__main__":
    main()
