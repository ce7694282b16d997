"""The emulator process's transport pieces on their own: the seqlock over a real
shared-memory block, and the child's table of pipe operations (a real spawned emulator)."""

from __future__ import annotations

import threading
from multiprocessing import shared_memory

import numpy as np
import pytest

from rbfm_sdk.errors import HalError
from rbfm_sdk.hal import create_backend
from rbfm_sdk.hal.mujoco_child import OPERATIONS, UNANSWERED
from rbfm_sdk.hal.mujoco_shm import CMD_FIELDS, EmulatorBlock, block_size


@pytest.fixture
def block():
    shm = shared_memory.SharedMemory(create=True, size=block_size(7, 3))
    blk = EmulatorBlock(shm.buf, 7, 3)
    blk.clear()
    yield blk
    del blk
    try:
        shm.close()
    except BufferError:  # a view still held by a failed test's traceback
        pass
    shm.unlink()


def test_a_sample_written_is_read_whole_once_and_the_regions_are_apart(block):
    assert block.state.read(tries=1, unless=-1) is not None  # count 0: the zeroed block
    assert block.state.read(tries=1, unless=0) is None  # nothing written: nothing new
    block.state.write(1.5, np.arange(3.0), np.full(3, 9.0))
    count, snap = block.state.read(tries=1, unless=0)
    assert count == 2 and snap.tolist() == [1.5, 0, 1, 2, 9, 9, 9]
    snap[0] = -1.0  # a copy, not a view on the block
    assert block.state.data[0] == 1.5
    assert block.state.read(tries=1, unless=count) is None  # already seen
    block.command.write(*[np.full(3, float(i)) for i in range(len(CMD_FIELDS))])
    assert block.command.count == 2 and block.state.count == 2
    assert block.command.data.reshape(5, 3)[:, 0].tolist() == [0, 1, 2, 3, 4]
    assert block.state.read(tries=1, unless=-1)[1][0] == 1.5  # untouched by the command


def test_a_read_during_a_write_is_refused_not_torn(block):
    seq = np.ndarray((8,), dtype=np.int64, buffer=block.state.data.base)  # the header
    seq[0] = 3  # a writer stopped between its two increments
    assert block.state.read(tries=64, unless=0) is None
    seq[0] = 4
    assert block.state.read(tries=1, unless=0) is not None


def test_a_concurrent_writer_never_shows_a_mixed_sample(block):
    stop = threading.Event()

    def writer() -> None:
        k = 0.0
        while not stop.is_set():
            k += 1.0
            block.state.write(k, np.full(3, k), np.full(3, k))  # three parts: a switch between

    t = threading.Thread(target=writer)
    t.start()
    try:
        seen = 0
        for _ in range(20000):
            got = block.state.read(tries=64, unless=-1)
            if got is not None:
                assert np.all(got[1] == got[1][0]), got[1]
                seen += 1
    finally:
        stop.set()
        t.join()
    assert seen > 0


def test_the_child_answers_its_operations_and_refuses_an_unknown_one_by_name(robot):
    assert set(OPERATIONS) == {"reset", "band", "stats", "render"} and set(UNANSWERED) == {"push"}
    with create_backend("mujoco", robot, lockstep=False) as sim:
        assert sim._call("stats").steps >= 0
        with pytest.raises(HalError, match=r"unknown operation 'teleport'"):
            sim._call("teleport")
        assert sim.read_state() is not None  # the child still serves
