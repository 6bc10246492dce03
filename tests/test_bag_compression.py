"""Compressed MCAP chunks (lz4, zstd): written by our writer and by rosbags', read on the fast
path equal to their uncompressed twins, a flipped byte refused naming its chunk, a truncated
bag reindexed to its complete chunks."""

import struct

import numpy as np
import pytest
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, Writer

from acrl_policy.policy_file import load_policy
from acrl_sim import bag
from acrl_sim.bag import read
from acrl_sim.bag.codecs import CodecError, decompress
from acrl_sim.bag_recover import reindex
from acrl_sim.world import TaskConfig
from gail_trainer.expert.generate_demos import generate_demos

TASK = TaskConfig()
CODECS = ["lz4", "zstd"]
FIELDS = ("states", "actions", "rewards", "lambdas", "run", "step", "done")


def chunk_codecs(path) -> list[str]:
    with Reader(path) as r:
        return [c.compression for st in r.storage.storages for c in st.chunks]


def assert_same(a: bag.Transitions, b: bag.Transitions) -> None:
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    np.testing.assert_array_equal(a.next_states[~a.done], b.next_states[~b.done])


def fast_only(monkeypatch) -> None:
    def no_slow_path(*_):
        raise AssertionError("the MCAP bag took the slow path")

    monkeypatch.setattr(read, "_read_slow", no_slow_path)


@pytest.fixture(scope="module")
def plain(random_expert, tmp_path_factory):
    """Demos of 30 runs x 400 steps (several chunks), uncompressed."""
    path = tmp_path_factory.mktemp("plain") / "d"
    pol = load_policy(random_expert, 2)
    generate_demos(pol, TASK, path, runs=30, steps=400, seed=5, compression="none")
    return path, bag.read_bag(path, 2)


@pytest.mark.parametrize("codec", CODECS)
def test_our_compressed_demos_read_on_the_fast_path_equal_to_uncompressed(
    codec, plain, random_expert, tmp_path, monkeypatch
):
    path = tmp_path / codec
    pol = load_policy(random_expert, 2)
    generate_demos(pol, TASK, path, runs=30, steps=400, seed=5, compression=codec)
    codecs = chunk_codecs(path)
    assert len(codecs) >= 3 and set(codecs) == {codec}
    size = sum(f.stat().st_size for f in path.glob("*.mcap"))
    assert size < 0.6 * sum(f.stat().st_size for f in plain[0].glob("*.mcap"))
    fast_only(monkeypatch)
    assert_same(bag.read_bag(path, 2), plain[1])
    with Reader(path) as r:  # and rosbags reads every message of it
        assert sum(1 for c, _, _ in r.messages() if c.topic == bag.POSE_TOPIC) == 30 * 400


def rosbags_bag(path, msgs, n, codec: str | None) -> None:
    """The schema's messages for n steps written by rosbags' own writer and chunk code, its
    chunks compressed with ``codec`` (zstd: rosbags' storage compression; lz4: its compressor
    swapped for lz4's frame)."""
    import lz4.frame

    w = Writer(path, version=9, storage_plugin=bag.STORAGES["mcap"])
    if codec == "zstd":
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w:
        if codec == "lz4":
            w.storage.compression, w.storage.compressor = "lz4", lz4.frame.compress
        conns = {
            t: w.add_connection(t, msgtype, typestore=bag.TYPESTORE)
            for t, (msgtype, _) in bag.SCHEMA.items()
        }
        for i in range(n):
            for topic in sorted(bag.SCHEMA, key=lambda t: bag.SCHEMA[t][1]):
                w.write(conns[topic], bag.log_time(i, topic), msgs[topic][i].data)


@pytest.mark.parametrize("codec", CODECS)
def test_rosbags_compressed_chunks_read_equal_to_their_uncompressed_twin(
    codec, tmp_path, monkeypatch
):
    n, runs = 6000, 3
    rng = np.random.default_rng(4)
    angle = rng.uniform(0, 2 * np.pi, n)
    msgs = bag.StepEncoder(TASK.region_names).encode(
        np.tile(np.arange(n // runs), runs),
        rng.uniform(0, 10, (n, 2)),
        np.stack([np.cos(angle), np.sin(angle)], axis=1),
        rng.integers(0, 2, (n, 2)).astype(float),
        rng.uniform(0, 5, (n, 2)),
    )
    rosbags_bag(tmp_path / "plain", msgs, n, None)
    rosbags_bag(tmp_path / codec, msgs, n, codec)
    assert set(chunk_codecs(tmp_path / "plain")) == {""}
    assert (
        set(chunk_codecs(tmp_path / codec)) == {codec} and len(chunk_codecs(tmp_path / codec)) > 2
    )
    fast_only(monkeypatch)
    a, b = bag.read_bag(tmp_path / "plain", 2), bag.read_bag(tmp_path / codec, 2)
    assert len(a) == n
    assert_same(b, a)


def demos(random_expert, path, seed: int, codec: str):
    """30 runs x 400 steps of demos (several chunks) with ``codec`` chunks."""
    pol = load_policy(random_expert, 2)
    generate_demos(pol, TASK, path, runs=30, steps=400, seed=seed, compression=codec)
    return path


def chunks_of(path) -> list[tuple[int, int]]:
    with Reader(path) as r:
        return [(c.chunk_start_offset, c.chunk_length) for c in r.storage.storages[0].chunks]


@pytest.mark.parametrize("codec", CODECS)
def test_a_flipped_byte_in_a_compressed_chunk_fails_in_one_line_naming_its_offset(
    codec, random_expert, tmp_path
):
    path = demos(random_expert, tmp_path / "d", 1, codec)
    mcap = next(path.glob("*.mcap"))
    start, length = chunks_of(path)[2]
    data = bytearray(mcap.read_bytes())
    name_len = struct.unpack_from("<I", data, start + 37)[0]
    assert bytes(data[start + 41 : start + 41 + name_len]).decode() == codec
    (stored_len,) = struct.unpack_from("<Q", data, start + 41 + name_len)
    at = start + 41 + name_len + 8  # the compressed records
    (size,) = struct.unpack_from("<Q", data, start + 25)  # their uncompressed size
    records = bytes(decompress(codec, bytes(data[at : at + stored_len]), size))
    mid = at + stored_len // 2
    for flip in range(mid, at + stored_len):  # mid-records, on a byte the codec reads (zstd
        # leaves some bits of its entropy-coded streams unread: a flip there changes nothing)
        data[flip] ^= 0x01
        try:
            if bytes(decompress(codec, bytes(data[at : at + stored_len]), size)) != records:
                break
        except CodecError:
            break
        data[flip] ^= 0x01
    else:
        raise AssertionError("no flipped byte changed the chunk")
    assert flip - mid < 64, flip - mid
    mcap.write_bytes(bytes(data))
    with pytest.raises(bag.BagError, match=f"chunk at byte {start} ") as err:
        bag.read_bag(path, 2)
    assert "\n" not in str(err.value) and "corrupt" in str(err.value)
    (path / "metadata.yaml").unlink()  # as a killed recorder leaves it
    with pytest.raises(bag.BagError, match=f"chunk at byte {start} "):
        reindex(path)
    assert mcap.read_bytes() == bytes(data) and not (tmp_path / "d.orig").exists()  # untouched


@pytest.mark.parametrize("codec", CODECS)
def test_a_truncated_compressed_bag_reindexes_to_its_complete_chunks(
    codec, random_expert, tmp_path
):
    path = demos(random_expert, tmp_path / "d", 2, codec)
    whole = bag.read_bag(path, 2)
    with Reader(path) as r:
        chunks = list(r.storage.storages[0].chunks)
    # the writer's chunks hold whole steps: chunks 0-2 end with the action of this step
    complete = chunks[2].message_end_time // bag.DEFAULT_STEP_PERIOD_NS + 1
    mcap = next(path.glob("*.mcap"))
    start, length = chunks[3].chunk_start_offset, chunks[3].chunk_length
    with open(mcap, "r+b") as f:  # killed while writing chunk 3: the summary never came
        f.truncate(start + length // 2)
    (path / "metadata.yaml").unlink()
    rep = reindex(path)
    assert rep["truncated_tail"] == 1
    got = bag.read_bag(path, 2)
    assert len(got) == rep["steps"] == complete and complete < len(whole)
    for field in ("states", "actions", "rewards", "lambdas", "step"):
        np.testing.assert_array_equal(
            getattr(got, field), getattr(whole, field)[: len(got)], err_msg=field
        )
    assert set(chunk_codecs(path)) == {codec}  # rewritten with the codec it had


def test_compression_is_checked_in_one_line(tmp_path):
    with pytest.raises(bag.BagError, match="compression 'gzip' is not one of") as err:
        bag.BagWriter(tmp_path / "a", compression="gzip")
    assert "\n" not in str(err.value)
    with pytest.raises(bag.BagError, match="needs the mcap storage"):
        bag.BagWriter(tmp_path / "b", "sqlite3", compression="lz4")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_generate_demos_cli_takes_the_compression(random_expert, tmp_path, capsys):
    from gail_trainer.expert import generate_demos as cli

    base = ["--policy", str(random_expert), "--runs", "2", "--steps", "50"]
    cli.main([*base, "--out", str(tmp_path / "z"), "--compression", "zstd"])
    assert set(chunk_codecs(tmp_path / "z")) == {"zstd"}
    cli.main([*base, "--out", str(tmp_path / "d")])  # the default
    assert set(chunk_codecs(tmp_path / "d")) == {bag.COMPRESSIONS[bag.DEFAULT_COMPRESSION]}
    assert len(bag.read_bag(tmp_path / "z", 2)) == 100
    with pytest.raises(SystemExit) as err:
        cli.main([*base, "--out", str(tmp_path / "g"), "--compression", "gzip"])
    assert err.value.code == 2 and not (tmp_path / "g").exists()
    assert "invalid choice: 'gzip'" in capsys.readouterr().err
