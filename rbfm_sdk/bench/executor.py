"""Where a bench's shares run: in this process, on local worker processes (spawned), or as
Ray tasks (one CPU each); in every case the driver receives each share's messages as they
happen, writes every finished episode's record (:mod:`rbfm_sdk.bench.records`) and moves
the progress on."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rbfm_sdk.bench.job import BenchJob
from rbfm_sdk.bench.progress import MILLI
from rbfm_sdk.bench.records import write_record
from rbfm_sdk.bench.share import init_worker, ray_share, run_share

Shares = list[dict[str, dict[str, Any]]]


def split(pending: list[tuple[str, int]], n: int) -> list[list[tuple[str, int]]]:
    """Round-robin per system, so that every share gets a part of every system."""
    shares: list[list[tuple[str, int]]] = [[] for _ in range(n)]
    for i, task in enumerate(pending):
        shares[i % n].append(task)
    return [share for share in shares if share]


def execute(job: BenchJob, pending: list[tuple[str, int]], workers: int,
            ray_address: str | None, on_progress: Callable[[int], Any]) -> Shares:
    """Run ``pending`` in-process (``workers`` 1), on ``workers`` local processes or on Ray
    (``ray_address`` not ``None``), writing each episode's record as it arrives;
    ``on_progress(n)``: the progress moved on by ``n`` thousandths of an episode (it never
    reaches the whole before the last record has come). The shares' counts."""
    import multiprocessing
    import queue as queue_mod
    import time

    received, moved, shown = 0, 0, 0
    total = MILLI * len(pending)

    def handle(msg: dict[str, Any]) -> None:
        nonlocal received, moved, shown
        if "record" in msg:
            write_record(job, msg["system"], msg["index"], msg["record"])
            received += 1
        moved += msg["progress"]
        to = total if received == len(pending) else min(moved, total - 1)
        if to > shown:
            on_progress(to - shown)
            shown = to

    def drain(get_batch: Any, finished: Any, results: Any) -> Shares:
        """Handle messages until every share has returned and every record has come."""
        deadline = None
        while True:
            for msg in get_batch():
                handle(msg)
            if finished():
                shares = results()  # raises a share's error
                if received >= len(pending):
                    return shares
                deadline = deadline or time.monotonic() + 30.0
                if time.monotonic() > deadline:  # cannot happen unless a queue lost data
                    raise RuntimeError(f"bench: {len(pending) - received} episode records "
                                       "never arrived from the workers")

    if ray_address is not None:
        return _execute_ray(job, pending, workers, ray_address, drain)
    if workers == 1:
        return [run_share(job, pending, handle)]
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()

    def get_batch() -> list[dict[str, Any]]:
        try:
            out = [q.get(timeout=0.2)]
        except queue_mod.Empty:
            return []
        while True:
            try:
                out.append(q.get_nowait())
            except queue_mod.Empty:
                return out

    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=init_worker,
                             initargs=(q,)) as pool:
        futures = [pool.submit(run_share, job, share) for share in split(pending, workers)]
        return drain(get_batch, lambda: all(f.done() for f in futures),
                     lambda: [f.result() for f in futures])


def _execute_ray(job: BenchJob, pending: list[tuple[str, int]], workers: int,
                 address: str, drain: Any) -> Shares:
    """``--ray``: the shares as Ray tasks (one CPU each) on the cluster at ``address``, or
    on a local instance of ``workers`` CPUs started here (``address`` empty) and shut down
    after; an instance already initialised in this process is used as it is. Messages come
    back through a :class:`ray.util.queue.Queue`."""
    ray = import_ray()
    from ray.util.queue import Queue

    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        q = Queue()
        task = ray.remote(num_cpus=1)(ray_share)
        refs = [task.remote(job, share, q) for share in split(pending, workers)]

        def get_batch() -> list[dict[str, Any]]:
            ray.wait(refs, num_returns=len(refs), timeout=0.2)
            return list(q.get_nowait_batch(q.qsize()))

        def finished() -> bool:
            return len(ray.wait(refs, num_returns=len(refs), timeout=0)[0]) == len(refs)

        return drain(get_batch, finished, lambda: ray.get(refs))
    finally:
        if started:
            ray.shutdown()


def import_ray() -> Any:
    """The ``ray`` module (imported only for ``--ray``), or a :class:`ConfigError` naming
    the extra to install."""
    from rbfm_sdk.errors import ConfigError

    try:
        import ray
    except ImportError as exc:
        raise ConfigError(f"--ray: Ray is not installed ({exc}); install the extra: "
                          'pip install "rbfm-sdk[ray]"') from exc
    return ray
