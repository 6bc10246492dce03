"""The dual update of Algorithm 2 against hand-computed values."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dual_updater.dual import DualDynamics, RunDual, dual_trajectory
from dual_updater.state_file import StateFile, StateFileError


def test_t0_1_by_hand():
    d = DualDynamics([0.4, 0.4], eta=0.1, epoch=1)
    assert d.lambdas.tolist() == [0.0, 0.0]
    # outside both: lambda += 0.1 * 0.4
    np.testing.assert_allclose(d.step([0.0, 0.0]), [0.04, 0.04])
    # in region 1: lambda_1 -= 0.1 * 0.6 -> projected at 0; lambda_2 += 0.04
    np.testing.assert_allclose(d.step([1.0, 0.0]), [0.0, 0.08])
    np.testing.assert_allclose(d.step([0.0, 1.0]), [0.04, 0.02])
    np.testing.assert_allclose(d.step([0.0, 1.0]), [0.08, 0.0])


def test_projection_at_zero_is_not_a_running_sum():
    d = DualDynamics([0.4], eta=1.0, epoch=1)
    for _ in range(5):
        d.step([1.0])  # each step would subtract 0.6
    assert d.lambdas.tolist() == [0.0]
    np.testing.assert_allclose(d.step([0.0]), [0.4])  # recovers at once from 0


def test_epoch_t0_3_updates_once_per_epoch_with_the_epoch_mean():
    d = DualDynamics([0.5], eta=0.3, epoch=3)
    np.testing.assert_allclose(d.step([0.0]), [0.0])
    np.testing.assert_allclose(d.step([0.0]), [0.0])
    # epoch sum of (r - c) = -1.5 ; lambda = [0 - 0.3/3 * -1.5]_+ = 0.15
    np.testing.assert_allclose(d.step([0.0]), [0.15])
    d.step([1.0])
    d.step([1.0])
    # sum = 0.5 + 0.5 - 0.5 = 0.5 ; 0.15 - 0.1 * 0.5 = 0.10
    np.testing.assert_allclose(d.step([0.0]), [0.10])


def test_three_constraints_and_trajectory_rows_are_lambda_in_force():
    r = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 0]], dtype=float)
    c = [0.2, 0.3, 0.5]
    lam = dual_trajectory(r, c, eta=0.5, epoch=1)
    assert lam[0].tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(lam[1], [0.0, 0.15, 0.25])
    np.testing.assert_allclose(lam[2], [0.1, 0.0, 0.5])


def test_batched_equals_one_run_at_a_time():
    rng = np.random.default_rng(3)
    r = (rng.random((50, 4, 2)) < 0.4).astype(float)
    batched = dual_trajectory(r, [0.4, 0.3], eta=0.2, epoch=4)
    for i in range(4):
        np.testing.assert_allclose(batched[:, i], dual_trajectory(r[:, i], [0.4, 0.3], 0.2, 4))


def test_bad_arguments():
    with pytest.raises(ValueError):
        DualDynamics([0.4], eta=0.0)
    with pytest.raises(ValueError):
        DualDynamics([0.4], epoch=0)
    with pytest.raises(ValueError, match="shape"):
        DualDynamics([0.4, 0.4]).step([1.0])


@settings(max_examples=60, deadline=None)
@given(
    rewards=st.lists(
        st.lists(st.sampled_from([0.0, 1.0]), min_size=2, max_size=2), min_size=1, max_size=300
    ),
    eta=st.floats(0.01, 1.0),
)
def test_time_average_bound_holds_for_any_reward_sequence(rewards, eta):
    """With T_0 = 1: lambda_T >= eta * sum(c - r), i.e. mean(r) >= c - lambda_T / (eta T)."""
    r = np.array(rewards)
    d = DualDynamics([0.4, 0.4], eta=eta, epoch=1)
    for row in r:
        d.step(row)
    assert np.all(r.mean(axis=0) >= 0.4 - d.lambdas / (eta * len(r)) - 1e-9)


def test_run_dual_resumes_from_its_saved_state_exactly_mid_epoch(tmp_path):
    """RunDual + StateFile, as the node uses them across a kill -9: with T0 = 3 and the state
    saved mid-epoch, the restored updater's multipliers equal the uninterrupted ones; a re-sent
    step is answered with the same lambda, a later one is not applied, a damaged file refused."""
    rng = np.random.default_rng(3)
    rewards = rng.integers(0, 2, (50, 2)).astype(float)
    whole = RunDual([0.4, 0.3], eta=0.2, epoch=3)
    assert whole.on_rewards(7, 5, rewards[5]) == ("no_history", [])
    out = [lam for t in range(50) for _, lam in whole.on_rewards(7, t, rewards[t])[1]]
    first = RunDual([0.4, 0.3], eta=0.2, epoch=3)
    for t in range(20):  # step 20 is mid-epoch (20 % 3 == 2)
        first.on_rewards(7, t, rewards[t])
        state = StateFile(tmp_path, 7)
        state.save(*first.state()[1:])
    again = RunDual([0.4, 0.3], eta=0.2, epoch=3)
    again.restore(7, *StateFile(tmp_path, 7).load(2))
    event, resent = again.on_rewards(7, 19, rewards[19])
    assert event == "repeated" and [s for s, _ in resent] == [20]
    np.testing.assert_array_equal(resent[0][1], out[20])
    assert again.on_rewards(7, 22, rewards[22]) == ("ahead", [])
    assert again.on_rewards(8, 25, rewards[25]) == ("other_run", [])
    rest = [again.on_rewards(7, t, rewards[t])[1][0] for t in range(20, 50)]
    assert [s for s, _ in rest] == list(range(21, 51))
    np.testing.assert_array_equal(np.array([lam for _, lam in rest]), np.array(out[21:]))
    raw = bytearray(state.path.read_bytes())
    raw[30] ^= 0xFF
    state.path.write_bytes(bytes(raw))
    with pytest.raises(StateFileError, match="fails its CRC"):
        StateFile(tmp_path, 7).load(2)
    assert StateFile(tmp_path, 9).load(2) is None


def _record(run: int, step: int, lam, acc) -> bytes:
    """A well-formed record (valid CRC) of any values: what a forger with write access makes."""
    import struct
    import zlib

    from dual_updater.state_file import MAGIC

    body = MAGIC + struct.pack("<QQI", run, step, len(lam))
    body += np.concatenate([lam, acc]).astype("<f8").tobytes()
    return body + struct.pack("<I", zlib.crc32(body))


def test_state_file_refuses_symlinks_foreign_owners_and_bad_values(tmp_path):
    import os
    import stat

    folder = tmp_path / "dual"
    StateFile(folder, 1).save(3, np.array([0.5, 0.0]), np.zeros(2))
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700
    assert stat.S_IMODE(os.stat(folder / "1.state").st_mode) == 0o600
    loose = folder / "2.state"  # a file an older version made 0644 is tightened
    loose.write_bytes(b"")
    loose.chmod(0o644)
    StateFile(folder, 2).save(1, np.zeros(2), np.zeros(2))
    assert stat.S_IMODE(os.stat(loose).st_mode) == 0o600
    # a planted symlink is refused, never followed: its target is left as it was
    target = tmp_path / "target"
    target.write_bytes(b"keep")
    (folder / "7.state").symlink_to(target)
    with pytest.raises(StateFileError, match="a symlink"):
        StateFile(folder, 7).save(1, np.zeros(2), np.zeros(2))
    with pytest.raises(StateFileError, match="a symlink"):
        StateFile(folder, 7).load(2)
    assert target.read_bytes() == b"keep"
    linked = tmp_path / "linked"
    linked.symlink_to(folder)
    with pytest.raises(StateFileError, match="not a directory"):
        StateFile(linked, 8).save(1, np.zeros(2), np.zeros(2))
    # a forged record with a valid CRC but impossible values
    for lam in ([float("nan"), 0.0], [-1.0, 0.0], [float("inf"), 0.0]):
        (folder / "9.state").write_bytes(_record(9, 4, np.array(lam), np.zeros(2)))
        with pytest.raises(StateFileError, match="not finite with lambda >= 0"):
            StateFile(folder, 9).load(2)
    (folder / "9.state").write_bytes(_record(9, 4, np.array([0.1, 0.2]), np.zeros(2)))
    assert StateFile(folder, 9).load(2)[0] == 4
    if os.getuid() == 0:  # a folder another user owns
        other = tmp_path / "other"
        other.mkdir(mode=0o700)
        os.chown(other, 12345, -1)
        with pytest.raises(StateFileError, match="owned by uid 12345"):
            StateFile(other, 1).save(1, np.zeros(2), np.zeros(2))
        os.chown(folder / "9.state", 12345, -1)
        with pytest.raises(StateFileError, match="owned by uid 12345"):
            StateFile(folder, 9).load(2)
