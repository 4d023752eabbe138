"""The replay buffer's checkpoint: each row written once, and a resumed buffer equal to the saved one."""
import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer

from armnet_rl.checkpoints import RowSegments
from armnet_rl.errors import RunError


def _buffer(rows_dir, capacity):
    buffer = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, storage=LazyTensorStorage(capacity), batch_size=4,
                                               priority_key="td_error")
    writer = buffer._writer
    buffer.storage.checkpointer = RowSegments(rows_dir, lambda: writer._write_count)
    return buffer


def _rows(start, n):
    r = torch.arange(start, start + n)
    return TensorDict({"obs": r.view(-1, 1, 1).expand(n, 2, 3).to(torch.uint8),
                       "next": {"obs": (r + 1).view(-1, 1).expand(n, 2).to(torch.uint8)}, "td_error": r.float()}, [n])


def _priorities(buffer):
    sampler = buffer._sampler
    return [(sampler._sum_tree[i], sampler._min_tree[i]) for i in range(sampler._max_capacity)]


def _segment_rows(rows_dir):
    return sum(int(d.name.split("-")[2]) - int(d.name.split("-")[1]) for d in rows_dir.glob("rows-*"))


def test_each_row_is_written_once_and_the_buffer_comes_back_equal(tmp_path):
    capacity, rows_dir = 40, tmp_path / "rows"
    buffer = _buffer(rows_dir, capacity)
    written = 0
    for k in range(1, 5):  # four checkpoints of a buffer that does not wrap
        buffer.extend(_rows(written, 9))
        written += 9
        buffer.update_priority(torch.tensor([0, written - 1]), torch.tensor([5.0, 0.5]))
        buffer.dumps(tmp_path / f"dump-{k}")
        # What is on disk is the rows so far, once: not the storage again at every dump.
        assert _segment_rows(rows_dir) == written

        back = _buffer(rows_dir, capacity)
        back.loads(tmp_path / f"dump-{k}")
        assert len(back) == len(buffer) == written
        assert (back.storage._storage[:written] == buffer.storage._storage[:written]).all()
        assert back._writer._cursor == buffer._writer._cursor
        assert _priorities(back) == _priorities(buffer)


def test_a_buffer_that_wraps_around_is_compacted_and_still_comes_back_equal(tmp_path):
    capacity, rows_dir = 10, tmp_path / "rows"
    buffer = _buffer(rows_dir, capacity)
    written = 0
    for k in range(12):
        buffer.extend(_rows(written, 7))
        written += 7
        buffer.dumps(tmp_path / "dump")
        buffer.storage.checkpointer.remove_unlisted()
        assert _segment_rows(rows_dir) <= 3 * capacity
        back = _buffer(rows_dir, capacity)
        back.loads(tmp_path / "dump")
        assert len(back) == min(written, capacity)
        n = len(back)
        assert (back.storage._storage[:n] == buffer.storage._storage[:n]).all()
    # The newest rows overwrote the oldest, in order.
    assert sorted(buffer.storage._storage["td_error"].tolist()) == list(map(float, range(written - capacity, written)))


def test_a_missing_segment_is_a_clear_error(tmp_path):
    buffer = _buffer(tmp_path / "rows", 20)
    buffer.extend(_rows(0, 5))
    buffer.dumps(tmp_path / "dump")
    listed = json.loads((tmp_path / "dump" / "storage" / "segments.json").read_text())["segments"]
    for d in (tmp_path / "rows").glob("rows-*"):
        for f in sorted(d.rglob("*"), reverse=True):
            f.unlink() if f.is_file() else f.rmdir()
        d.rmdir()
    with pytest.raises(RunError, match=rf"rows-{listed[0][0]}-{listed[0][1]}.*missing"):
        _buffer(tmp_path / "rows", 20).loads(tmp_path / "dump")
