"""A pool of warm worker processes that run ``boxgrasp.plan``, behind a bounded queue.

The event loop never plans: it hands a job (points + options) to an idle worker over a pipe
and waits for the reply without blocking (``loop.add_reader`` on the pipe); a big cloud goes
through a shared-memory block kept per worker instead, so that nothing is made, faulted in and
unlinked per request. Each worker loads the planner once at start and plans one request at a
time; the pool is stateless between requests, so any worker can take any job.

Failure handling, each answered at once with a clear error:

* queue full → :class:`Busy` (503 with ``Retry-After``), never unbounded memory;
* the job's deadline passes while queued or planning → :class:`DeadlineExceeded` (504); a worker
  still planning is killed and replaced, so a runaway request costs nothing afterwards;
* a worker dies (killed, segfault) → :class:`WorkerDied` (500) for that request; the pool starts
  a replacement and later requests are served.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory

import numpy as np

log = logging.getLogger("boxgrasp.service.pool")


class PoolError(Exception):
    """Base of the pool's errors; ``status`` is the HTTP status the service answers with."""

    status = 500
    code = "internal"


class Busy(PoolError):
    status = 503
    code = "busy"


class DeadlineExceeded(PoolError):
    status = 504
    code = "deadline_exceeded"


class WorkerDied(PoolError):
    status = 500
    code = "worker_died"


class NotRunning(PoolError):
    status = 503
    code = "not_ready"


@dataclass
class Job:
    request_id: str
    points: np.ndarray | None  # (N, 3) float32 or float64; None for images
    options: dict  # PlanRequest fields, without the points
    images: dict | None = None  # encoded left/right or depth images (decoded by the worker)
    calibration: dict | None = None


@dataclass(frozen=True)
class _SharedArray:
    """A job's points left in the worker's shared-memory block (``name``) by the parent."""

    name: str
    shape: tuple
    dtype: str


class _Blocks:
    """The worker's side of its shared-memory block: opened once, kept mapped while the
    parent keeps sending the same one (it sends a new name when a cloud outgrows it)."""

    def __init__(self) -> None:
        self.block: SharedMemory | None = None

    def load(self, shared: _SharedArray) -> np.ndarray:
        if self.block is None or self.block.name != shared.name:
            if self.block is not None:
                self.block.close()
            self.block = SharedMemory(name=shared.name)
            # The parent owns the block and unlinks it; without this, Python 3.11's resource
            # tracker would count the worker's mapping as a leak of its own.
            resource_tracker.unregister(self.block._name, "shared_memory")  # noqa: SLF001
        dtype = np.dtype(shared.dtype)
        count = int(np.prod(shared.shape))
        # A copy: the parent writes the next job into the same pages.
        return np.frombuffer(self.block.buf, dtype, count).reshape(shared.shape).copy()


#: Clouds larger than this (bytes) go to the worker through its shared-memory block.
SHARED_MEMORY_BYTES = 256 * 1024
#: A worker's block grows in steps of this many bytes (a 1M-point float32 cloud: 12 steps).
SHARED_MEMORY_STEP = 1 << 20


@dataclass
class Reply:
    """What a worker sends back: ``kind`` is ``ok`` (``body``: the plan's JSON bytes, and its
    stage timings), ``input_error`` (``error``: the error dict) or ``error``."""

    kind: str
    body: bytes = b""
    error: dict | None = None
    timings: dict | None = None


def _worker_main(conn, warm: bool) -> None:
    """A worker process: load the planner, say ready, then plan jobs until told to stop."""
    # One BLAS thread per worker: the pool is the parallelism.
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    from boxgrasp.errors import InputError
    from boxgrasp.plan import plan, plan_images
    from boxgrasp.quality import shipped
    from boxgrasp.schema import HandType

    for hand in HandType:  # the weights, once per process
        shipped(hand)
    if warm:  # the first plan pays for imports and caches; pay it before the first request
        rng = np.random.default_rng(0)
        plan(rng.uniform(-0.03, 0.03, (500, 3)))
    conn.send(("ready", os.getpid()))
    blocks = _Blocks()
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        try:
            if job.images is not None:
                from service.decoders import decode_image

                images = {k: decode_image(k, v) for k, v in job.images.items()}
                result = plan_images(**images, calibration=job.calibration,
                                     request=job.options)
            else:
                points = (blocks.load(job.points) if isinstance(job.points, _SharedArray)
                          else job.points)
                result = plan(points, job.options)
            result.request_id = job.request_id
            reply = Reply("ok", result.model_dump_json().encode(), timings=result.timings)
        except InputError as error:
            reply = Reply("input_error", error=error.to_dict())
        except Exception as error:  # noqa: BLE001 - the request fails, the worker lives on
            log.exception("plan failed")
            reply = Reply("error", error={"code": "internal", "message": repr(error)})
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):
            return


class Worker:
    """One worker process and the parent's end of its pipe."""

    def __init__(self, context, warm: bool) -> None:
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_worker_main, args=(child, warm), daemon=True)
        self.process.start()
        child.close()
        self.pid = self.process.pid
        #: Big clouds reach this worker through one block, made at the first and kept (the
        #: pages stay mapped on both sides: no block to make, fault in and unlink per job).
        self.block: SharedMemory | None = None

    async def _receive(self, timeout: float | None):
        loop = asyncio.get_running_loop()
        future = loop.create_future()
        fd = self.conn.fileno()

        def readable() -> None:
            loop.remove_reader(fd)
            if future.done():
                return
            try:
                future.set_result(self.conn.recv())
            except (EOFError, OSError) as error:
                future.set_exception(WorkerDied(f"worker {self.pid} died: {error!r}"))

        loop.add_reader(fd, readable)
        try:
            return await asyncio.wait_for(future, timeout)
        finally:
            loop.remove_reader(fd)

    async def ready(self, timeout: float) -> None:
        message = await self._receive(timeout)
        if not (isinstance(message, tuple) and message[0] == "ready"):
            raise WorkerDied(f"worker {self.pid} sent {message!r} instead of ready")

    def _share(self, points: np.ndarray) -> _SharedArray:
        """Copy ``points`` into this worker's block (grown when too small)."""
        if self.block is None or self.block.size < points.nbytes:
            self._free_block()
            size = -(-points.nbytes // SHARED_MEMORY_STEP) * SHARED_MEMORY_STEP
            self.block = SharedMemory(create=True, size=size)
        np.ndarray(points.shape, points.dtype, buffer=self.block.buf)[:] = points
        return _SharedArray(self.block.name, points.shape, points.dtype.str)

    def _free_block(self) -> None:
        if self.block is not None:
            with contextlib.suppress(Exception):
                self.block.close()
                self.block.unlink()
            self.block = None

    async def call(self, job: Job, timeout: float) -> Reply:
        if job.points is not None and job.points.nbytes > SHARED_MEMORY_BYTES:
            # Big clouds travel through shared memory, not through the pipe's small buffer.
            job = dataclasses.replace(job, points=self._share(job.points))
        try:
            self.conn.send(job)
        except (BrokenPipeError, OSError) as error:
            raise WorkerDied(f"worker {self.pid} is gone: {error!r}") from None
        return await self._receive(timeout)

    def alive(self) -> bool:
        return self.process.is_alive()

    def kill(self) -> None:
        with contextlib.suppress(Exception):
            self.process.kill()
        self.process.join(timeout=5)
        with contextlib.suppress(Exception):
            self.conn.close()
        self._free_block()

    def stop(self, timeout: float = 5.0) -> None:
        with contextlib.suppress(Exception):
            self.conn.send(None)
        self.process.join(timeout=timeout)
        if self.process.is_alive():
            self.kill()
        self._free_block()


class Pool:
    """``workers`` warm processes and a queue of at most ``queue_depth`` waiting jobs."""

    def __init__(self, workers: int, queue_depth: int, *, warm: bool = True,
                 start_timeout: float = 120.0) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if queue_depth < 0:
            raise ValueError(f"queue_depth must be >= 0, got {queue_depth}")
        self.size = workers
        self.queue_depth = queue_depth
        self.warm = warm
        self.start_timeout = start_timeout
        self.context = mp.get_context("spawn")
        self.idle: asyncio.Queue[Worker] = asyncio.Queue()
        self.workers: set[Worker] = set()
        self.waiting = 0
        self.busy = 0
        self.restarts = 0
        self.running = False
        self._replacing: set[asyncio.Task] = set()

    @property
    def ready(self) -> bool:
        return self.running and self.idle.qsize() + self.busy >= self.size

    async def start(self) -> None:
        workers = [Worker(self.context, self.warm) for _ in range(self.size)]
        await asyncio.gather(*(w.ready(self.start_timeout) for w in workers))
        for worker in workers:
            self.workers.add(worker)
            self.idle.put_nowait(worker)
        self.running = True
        log.info("pool started", extra={"workers": [w.pid for w in workers]})

    async def _replace(self, dead: Worker) -> None:
        self.workers.discard(dead)
        dead.kill()
        self.restarts += 1
        worker = Worker(self.context, self.warm)
        try:
            await worker.ready(self.start_timeout)
        except Exception:  # noqa: BLE001 - try again rather than shrink the pool
            log.exception("replacement worker failed to start")
            worker.kill()
            if self.running:
                self._spawn_replacement(worker)
            return
        self.workers.add(worker)
        self.idle.put_nowait(worker)

    def _spawn_replacement(self, dead: Worker) -> None:
        task = asyncio.get_running_loop().create_task(self._replace(dead))
        self._replacing.add(task)
        task.add_done_callback(self._replacing.discard)

    async def submit(self, job: Job, deadline: float) -> Reply:
        """Plan ``job`` before ``deadline`` (a ``time.monotonic()`` value)."""
        if not self.running:
            raise NotRunning("the service is not accepting requests")
        if self.idle.empty() and self.waiting >= self.queue_depth:
            raise Busy(f"all {self.size} workers are busy and {self.waiting} requests wait "
                       f"(queue depth {self.queue_depth})")
        self.waiting += 1
        try:
            worker = await asyncio.wait_for(self.idle.get(), max(0.0, deadline - time.monotonic()))
        except TimeoutError:
            raise DeadlineExceeded("the deadline passed while the request waited for a "
                                   "worker") from None
        finally:
            self.waiting -= 1
        self.busy += 1
        try:
            reply = await worker.call(job, max(0.0, deadline - time.monotonic()))
        except TimeoutError:
            self._spawn_replacement(worker)
            raise DeadlineExceeded(f"planning took longer than the deadline; worker "
                                   f"{worker.pid} was stopped and replaced") from None
        except WorkerDied:
            self._spawn_replacement(worker)
            raise
        except BaseException:  # cancelled: the worker's state is unknown, replace it
            self._spawn_replacement(worker)
            raise
        finally:
            self.busy -= 1
        self.idle.put_nowait(worker)
        return reply

    async def close(self, grace: float = 30.0) -> None:
        """Stop taking requests, let the in-flight ones finish (up to ``grace`` s), stop."""
        self.running = False
        end = time.monotonic() + grace
        while (self.busy or self.waiting) and time.monotonic() < end:
            await asyncio.sleep(0.02)
        for task in list(self._replacing):
            task.cancel()
        for worker in list(self.workers):
            worker.stop()
        self.workers.clear()
