"""What the world keeps per step stays bounded on a long run: moments, step times, chunk indexes, checkpoints."""

import math
import tracemalloc
import zipfile

import numpy as np
import pytest
from encircle_msgs_py import topics
from encircle_world.metrics import RunningMoments
from encircle_world.recording import Recorder, _SpilledChunkIndexes
from encircle_world.run_files import write_trajectories, write_trajectories_in_blocks
from encircle_world.step_times import StepTimes
from geometry_msgs.msg import PointStamped
from mcap.reader import make_reader


def test_running_moments_agree_with_numpy_to_rounding():
    rng = np.random.default_rng(3)
    for n in (2, 3, 50, 5000):
        x = rng.normal(0.7, 2.5, n) + 1e3 * (n == 50)  # an offset mean too
        m = RunningMoments()
        for v in x:
            m.add(float(v))
        assert m.count == n
        assert m.mean == pytest.approx(float(np.mean(x)), rel=1e-12, abs=1e-12)
        assert m.std == pytest.approx(float(np.std(x, ddof=1)), rel=1e-9)
    empty, one = RunningMoments(), RunningMoments()
    one.add(4.0)
    assert math.isnan(empty.mean) and math.isnan(empty.std) and one.mean == 4.0 and math.isnan(one.std)


def test_step_times_keep_nothing_unless_the_run_is_profiled(tmp_path, monkeypatch):
    monkeypatch.delenv("ENCIRCLE_PROFILE_DIR", raising=False)
    quiet = StepTimes()
    for _ in range(100):
        quiet.mark({"inputs": 3, "watch": 5})
    assert quiet.wall_s == quiet.cpu_s == quiet.deliveries == []
    monkeypatch.setenv("ENCIRCLE_PROFILE_DIR", str(tmp_path))
    profiled = StepTimes()
    profiled.mark({"inputs": 3})
    assert len(profiled.wall_s) == len(profiled.deliveries) == 1


def test_the_recordings_chunk_indexes_wait_on_disk_and_the_summary_lists_every_one(tmp_path):
    warm, steps = 400, 1400
    recorder = Recorder(tmp_path)
    storage = recorder._writer.storage
    assert isinstance(storage.chunks, _SpilledChunkIndexes)

    def record(k):
        msg = PointStamped()
        msg.point.x = float(k)
        recorder.write(topics.WORLD_TRUTH, msg, k * 100_000_000)
        recorder.flush()  # a chunk a step, as the world node does

    for k in range(warm):  # rclpy's serialisation settles in first
        record(k)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for k in range(warm, steps):
        record(k)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 50 * (steps - warm), grown  # in memory the indexes took ~0.5 KB a step
    recorder.close()
    (mcap_file,) = (tmp_path / "recording").glob("*.mcap")
    with mcap_file.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert len(summary.chunk_indexes) == steps and summary.statistics.message_count == steps
        xs = [m.log_time for _, _, m in reader.iter_messages()]
    assert xs == [k * 100_000_000 for k in range(steps)]


def test_a_checkpoint_written_block_by_block_is_the_file_of_the_whole_arrays(tmp_path):
    rng = np.random.default_rng(0)
    fields = {"times_s": (), "positions_m": (3, 2), "obstacles_m": (0, 2), "commands": (3, 3)}
    blocks = [{name: rng.normal(size=(rows, *shape)) for name, shape in fields.items()} for rows in (4, 7, 1)]
    parts = []
    for n, block in enumerate(blocks[:-1]):
        path = tmp_path / f"steps_{n}.npz"
        np.savez(path, **block)
        parts.append(path)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_trajectories_in_blocks(tmp_path / "a", parts, blocks[-1])
    whole = {name: np.concatenate([b[name] for b in blocks]) for name in fields}
    write_trajectories(tmp_path / "b", compressed=False, **whole)
    with np.load(tmp_path / "a" / "trajectories.npz") as a, np.load(tmp_path / "b" / "trajectories.npz") as b:
        assert a.files == b.files == list(fields)
        for name in fields:
            assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape
            np.testing.assert_array_equal(a[name], b[name])
    with zipfile.ZipFile(tmp_path / "a" / "trajectories.npz") as archive:
        assert all(info.compress_type == zipfile.ZIP_STORED for info in archive.infolist())
