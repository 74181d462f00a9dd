"""A pool of warm worker processes that decode and plan, behind a bounded queue.

The event loop never parses nor plans: it hands a job (a request's body as it arrived, or
points, with the options) to an idle worker over a pipe and waits for the reply without
blocking (``loop.add_reader`` on the pipe); a big body goes through a shared-memory block kept
per worker instead (when ``/dev/shm`` has room for it), so that nothing is made, faulted in and
unlinked per request. Each worker loads the planner once at start, decodes the body (see
:func:`service.decoders.decode`), tells the parent the request's own deadline, and plans one
request at a time; the pool is stateless between requests, so any worker can take any job.

Failure handling, each answered at once with a clear error:

* queue full, or the expected wait longer than the request's deadline → :class:`Busy` (503
  with ``Retry-After``), never unbounded memory;
* the deadline passes while queued or planning → :class:`DeadlineExceeded` (504); a worker
  still planning is left to finish (its answer dropped) so that short deadlines cannot kill
  workers faster than they start, and stopped and replaced only past ``hard_limit_s``;
* a worker found dead when a job is handed to it is replaced and the job goes to another
  (once); a worker that dies while planning (killed, segfault) → :class:`WorkerDied` (500) for
  that request; the pool starts a replacement and later requests are served.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import logging
import multiprocessing as mp
import os
import signal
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
    """What a worker plans: decoded ``points`` with their ``options``, or a request's ``body``
    of media type ``kind`` (the options are inside it, or the ``query`` parameters), or the
    ``parts`` of a multipart body (images, calibration and request JSON)."""

    request_id: str
    points: np.ndarray | None = None  # (N, 3) or (H, W, 3), float32 or float64
    options: dict | None = None  # PlanRequest fields, without the points
    kind: str | None = None
    body: bytes | None = None
    query: list[tuple[str, str]] | None = None
    parts: dict[str, bytes] | None = None
    markers: bool = False  # also the plan as a ROS 2 MarkerArray (CDR), for rviz2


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

    def _open(self, shared: _SharedArray) -> None:
        if self.block is None or self.block.name != shared.name:
            if self.block is not None:
                self.block.close()
            self.block = SharedMemory(name=shared.name)
            # The parent owns the block and unlinks it; without this, Python 3.11's resource
            # tracker would count the worker's mapping as a leak of its own.
            resource_tracker.unregister(self.block._name, "shared_memory")  # noqa: SLF001

    def load(self, shared: _SharedArray) -> np.ndarray:
        self._open(shared)
        dtype = np.dtype(shared.dtype)
        count = int(np.prod(shared.shape))
        # A copy: the parent writes the next job into the same pages.
        return np.frombuffer(self.block.buf, dtype, count).reshape(shared.shape).copy()

    def load_bytes(self, shared: _SharedArray) -> bytes:
        """A body sent as bytes (uint8): copied once, as bytes (not an array, then bytes)."""
        self._open(shared)
        return bytes(self.block.buf[:int(np.prod(shared.shape)) * np.dtype(shared.dtype).itemsize])


#: Clouds larger than this (bytes) go to the worker through its shared-memory block.
SHARED_MEMORY_BYTES = 256 * 1024
#: A worker's block grows in steps of this many bytes (a 1M-point float32 cloud: 12 steps).
SHARED_MEMORY_STEP = 1 << 20
#: How much lower than the server's a worker's scheduling priority is (``nice``).
WORKER_NICE = 5


def _shm_free() -> int:
    """Bytes free in ``/dev/shm`` (0 where there is none)."""
    try:
        stat = os.statvfs("/dev/shm")
    except OSError:
        return 0
    return stat.f_bavail * stat.f_frsize


@dataclass
class Reply:
    """What a worker sends back: ``kind`` is ``ok`` (``body``: the plan's JSON bytes, and its
    stage timings), ``input_error`` (``error``: the error dict) or ``error``."""

    kind: str
    body: bytes = b""
    error: dict | None = None
    timings: dict | None = None
    markers: bytes | None = None


def _worker_main(conn, warm: bool, limits) -> None:
    """A worker process: load the planner, say ready, then decode and plan jobs until told to
    stop. Ctrl-C reaches the whole process group: the parent drains the requests in flight,
    so a worker ignores it and finishes its own."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Plans fill the cores; the server process that admits, sheds and answers health checks
    # must not wait behind them for a time slice (a 503 within 100 ms of its headers, with
    # every core planning): workers run at a lower priority, which costs them nothing when
    # the server is idle.
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICE)
    # One BLAS thread per worker: the pool is the parallelism.
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    from boxgrasp import compiled
    from boxgrasp.plan import plan
    from boxgrasp.quality import shipped
    from boxgrasp.schema import HandType
    from service import decoders  # noqa: F401  (its compiled loop, for compiled.warm)

    for hand in HandType:  # the weights, once per process
        shipped(hand)
    if warm:  # the first plan pays for imports and caches; pay it before the first request
        compiled.warm()  # the compiled loops: from numba's cache, or compiled (seconds) once
        rng = np.random.default_rng(0)
        plan(rng.uniform(-0.03, 0.03, (500, 3)))
    # What the process has loaded (modules, the weights, the compiled loops, the warm-up's
    # caches: some 130k objects) is moved out of the collector's reach; a full collection
    # would walk it all, about 90 ms on a 2-core machine, once every hundred plans or so
    # (bench/pauses.py).
    gc.collect()
    gc.freeze()
    conn.send(("ready", os.getpid()))
    blocks = _Blocks()
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        reply = _run(job, blocks, limits, conn)
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):
            return


def _run(job: Job, blocks: _Blocks, limits, conn) -> Reply:
    """Decode and plan one job; every failure is a :class:`Reply` with a code, nothing
    internal in its message (the traceback goes to the log with the request id)."""
    from boxgrasp.errors import InputError
    from boxgrasp.plan import plan, plan_images
    from service.decoders import admit_image, decode, decode_image, from_parts

    try:
        points, options, images, frame_id = job.points, job.options or {}, None, None
        if isinstance(points, _SharedArray):
            points = blocks.load(points)
        body = blocks.load_bytes(job.body) if isinstance(job.body, _SharedArray) else job.body
        if job.parts is not None:
            encoded, calibration, options = from_parts(job.parts)
            images = {"images": encoded, "calibration": calibration}
        elif body is not None:
            decoded = decode(job.kind, body, job.query or (), limits)
            points, options, images = decoded.points, decoded.options, decoded.images
            frame_id = decoded.frame_id
        conn.send(("accepted", options.get("deadline_ms")))
        if images is not None:
            for name, data in images["images"].items():
                admit_image(name, data, limits)
            decoded = {k: decode_image(k, v) for k, v in images["images"].items()}
            result = plan_images(**decoded, calibration=images["calibration"], request=options)
        else:
            result = plan(points, options)
        result.request_id = job.request_id
        result.frame_id = frame_id
        markers = None
        if job.markers:
            from service.markers import marker_array

            markers = marker_array(result.model_dump(mode="json"), frame_id or "world")
        return Reply("ok", result.model_dump_json().encode(), timings=result.timings,
                     markers=markers)
    except InputError as error:
        return Reply("input_error", error=error.to_dict())
    except Exception:  # noqa: BLE001 - the request fails, the worker lives on
        log.exception("plan failed", extra={"request_id": job.request_id})
        return Reply("error", error={"code": "internal", "message": (
            f"the planner failed on this request (request id {job.request_id}); the "
            "service's log has the details")})


class Worker:
    """One worker process and the parent's end of its pipe."""

    def __init__(self, context, warm: bool, limits=None) -> None:
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_worker_main, args=(child, warm, limits),
                                       daemon=True)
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

    def _share(self, array: np.ndarray) -> _SharedArray | None:
        """Copy ``array`` into this worker's block (grown when too small); None when
        ``/dev/shm`` has no room for it (a container's is 64 MB: a block past it would kill the
        process with SIGBUS at the first write), and the array goes through the pipe."""
        if self.block is None or self.block.size < array.nbytes:
            size = -(-array.nbytes // SHARED_MEMORY_STEP) * SHARED_MEMORY_STEP
            held = self.block.size if self.block is not None else 0
            if _shm_free() + held < 2 * size:  # leave room for the other workers' blocks
                return None
            self._free_block()
            self.block = SharedMemory(create=True, size=size)
        np.ndarray(array.shape, array.dtype, buffer=self.block.buf)[:] = array
        return _SharedArray(self.block.name, array.shape, array.dtype.str)

    def _free_block(self) -> None:
        if self.block is not None:
            with contextlib.suppress(Exception):
                self.block.close()
                self.block.unlink()
            self.block = None

    def send(self, job: Job) -> None:
        """Hand ``job`` over: big clouds and bodies through shared memory, not through the
        pipe's small buffer. :class:`WorkerDied` when the worker is gone."""
        if job.points is not None and job.points.nbytes > SHARED_MEMORY_BYTES:
            job = dataclasses.replace(job, points=self._share(job.points) or job.points)
        elif job.body is not None and len(job.body) > SHARED_MEMORY_BYTES:
            shared = self._share(np.frombuffer(job.body, np.uint8))
            job = dataclasses.replace(job, body=shared or job.body)
        try:
            self.conn.send(job)
        except (BrokenPipeError, OSError) as error:
            raise WorkerDied(f"worker {self.pid} is gone: {error!r}") from None

    async def answer(self, deadline: float, arrived: float) -> Reply:
        """The reply to the job sent, by ``deadline`` (``time.monotonic()``) or the request's
        own deadline from when it ``arrived``, whichever is first (the worker says the
        request's after decoding it); :class:`TimeoutError` past it."""
        message = await self._receive(max(0.0, deadline - time.monotonic()))
        if isinstance(message, tuple) and message[0] == "accepted":
            if message[1]:
                deadline = min(deadline, arrived + message[1] / 1e3)
            message = await self._receive(max(0.0, deadline - time.monotonic()))
        return message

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


class Reservation:
    """A place in a pool's queue (counted in :attr:`Pool.waiting` until released)."""

    def __init__(self, pool: Pool) -> None:
        self.pool = pool
        self.held = True
        pool.waiting += 1

    def release(self) -> None:
        if self.held:
            self.held = False
            self.pool.waiting -= 1


class Pool:
    """``workers`` warm processes and a queue of at most ``queue_depth`` waiting jobs; a
    worker past a request's deadline is given up to ``hard_limit_s`` to finish before it is
    stopped and replaced."""

    def __init__(self, workers: int, queue_depth: int, *, warm: bool = True,
                 start_timeout: float = 120.0, limits=None, hard_limit_s: float = 30.0) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if queue_depth < 0:
            raise ValueError(f"queue_depth must be >= 0, got {queue_depth}")
        self.size = workers
        self.queue_depth = queue_depth
        self.warm = warm
        self.limits = limits
        self.start_timeout = start_timeout
        self.hard_limit_s = hard_limit_s
        self.context = mp.get_context("spawn")
        self.idle: asyncio.Queue[Worker] = asyncio.Queue()
        self.workers: set[Worker] = set()
        self.waiting = 0
        self.busy = 0
        self.overdue = 0  # workers finishing a request whose deadline passed
        self.restarts = 0
        self.running = False
        #: A moving average of the time a job takes (s), for the expected wait.
        self.service_s = 0.05
        self._tasks: set[asyncio.Task] = set()

    @property
    def alive(self) -> int:
        return sum(w.alive() for w in self.workers)

    @property
    def ready(self) -> bool:
        """Running with every worker alive and started (a worker killed while idle counts
        as missing until its replacement is up)."""
        return self.running and self.alive >= self.size

    @property
    def queued(self) -> int:
        """Reservations no idle worker will take: a reservation is held from the request head
        until the body is read and the job takes a worker, so idle workers already promised to
        earlier heads are not free (negative: idle workers to spare)."""
        return self.waiting - self.idle.qsize()

    def expected_wait(self) -> float:
        """How long a new job would wait for a worker (s): none when an idle worker is not yet
        promised to an earlier request, else its place in the queue over the workers, at the
        recent time per job."""
        if self.queued < 0:
            return 0.0
        return (self.queued + 1) / self.size * self.service_s

    def admit(self, deadline: float) -> None:
        """:class:`Busy` at once when a job due by ``deadline`` cannot get a worker in time:
        the queue is full, or the expected wait is past the deadline."""
        if not self.running:
            raise NotRunning("the service is not accepting requests")
        queued = self.queued
        if queued >= self.queue_depth:
            raise Busy(f"all {self.size} workers are busy or promised and {queued} "
                       f"requests wait (queue depth {self.queue_depth})")
        wait = self.expected_wait()
        if wait > deadline - time.monotonic():
            raise Busy(f"the expected wait for a worker, {wait * 1e3:.0f} ms, is past the "
                       f"request's deadline")

    async def start(self) -> None:
        workers = [Worker(self.context, self.warm, self.limits) for _ in range(self.size)]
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
        worker = Worker(self.context, self.warm, self.limits)
        try:
            await worker.ready(self.start_timeout)
        except Exception:  # noqa: BLE001 - try again rather than shrink the pool
            log.exception("replacement worker failed to start")
            worker.kill()
            if self.running:
                self._spawn(self._replace(worker))
            return
        self.workers.add(worker)
        self.idle.put_nowait(worker)

    def _spawn(self, coroutine) -> None:
        task = asyncio.get_running_loop().create_task(coroutine)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _take(self, deadline: float) -> Worker:
        """An idle worker that is alive (dead ones found on the way are replaced)."""
        while True:
            worker = await asyncio.wait_for(self.idle.get(),
                                            max(0.0, deadline - time.monotonic()))
            if worker.alive():
                return worker
            log.warning("an idle worker had died", extra={"pid": worker.pid})
            self._spawn(self._replace(worker))

    def reserve(self, deadline: float) -> Reservation:
        """A place in the queue for a job due by ``deadline``, held from admission (before
        its body is read) until it gets a worker; :class:`Busy` when there is none."""
        self.admit(deadline)
        return Reservation(self)

    async def submit(self, job: Job, deadline: float, arrived: float | None = None,
                     reservation: Reservation | None = None) -> Reply:
        """Plan ``job`` before ``deadline`` (a ``time.monotonic()`` value), or the request's
        own deadline counted from when it ``arrived``, in the place ``reservation`` holds
        (one is taken now when none is given)."""
        reservation = reservation or self.reserve(deadline)
        arrived = time.monotonic() if arrived is None else arrived
        try:
            worker = await self._take(deadline)
            try:
                worker.send(job)
            except WorkerDied:  # gone between the check and the hand-over: once more
                self._spawn(self._replace(worker))
                worker = await self._take(deadline)
                worker.send(job)
        except TimeoutError:
            raise DeadlineExceeded("the deadline passed while the request waited for a "
                                   "worker") from None
        finally:
            reservation.release()
        self.busy += 1
        started = time.monotonic()
        try:
            reply = await worker.answer(deadline, arrived)
        except TimeoutError:
            self.overdue += 1
            self._spawn(self._finish(worker, started))
            raise DeadlineExceeded("planning took longer than the deadline; the answer is "
                                   "dropped") from None
        except WorkerDied:
            self._spawn(self._replace(worker))
            raise
        except asyncio.CancelledError:  # the client hung up: finish, drop the answer
            self.overdue += 1
            self._spawn(self._finish(worker, started))
            raise
        finally:
            self.busy -= 1
        self._took(time.monotonic() - started)
        self.idle.put_nowait(worker)
        return reply

    def _took(self, seconds: float) -> None:
        self.service_s += 0.2 * (seconds - self.service_s)

    async def _finish(self, worker: Worker, started: float) -> None:
        """Let an overdue worker finish (its answer dropped) and take jobs again; stop and
        replace it past ``hard_limit_s`` from when it started."""
        try:
            await worker.answer(started + self.hard_limit_s, started)
            self._took(time.monotonic() - started)
            self.idle.put_nowait(worker)
        except (TimeoutError, WorkerDied):
            await self._replace(worker)
        finally:
            self.overdue -= 1

    async def close(self, grace: float = 30.0) -> None:
        """Stop taking requests, let the in-flight ones finish (up to ``grace`` s), stop."""
        self.running = False
        end = time.monotonic() + grace
        while (self.busy or self.waiting) and time.monotonic() < end:
            await asyncio.sleep(0.02)
        for task in list(self._tasks):
            task.cancel()
        for worker in list(self.workers):
            worker.stop()
        self.workers.clear()
