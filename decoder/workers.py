"""Worker processes for the costly work a call does on hostile input: checking an FDP
(the server) and personalising a face from it (a receiver).

Why processes and not threads: reading an FDP and personalising a head are pure Python
and numpy for up to seconds; in a thread they hold the GIL long enough to stall the
event loop that relays or decodes everyone else's stream (a 32 MiB run of spaces in an
FDP's JSON froze every other participant for over a second).  A separate process
shares nothing with the loop, and it can be *killed*: each job has a hard time limit,
and a worker over it is killed and replaced, its job refused.  Each worker runs with a
bounded address space (:data:`~.limits.MAX_WORKER_BYTES`), so a decompression bomb
fails there with a ``MemoryError``, and at a lower CPU priority than the loop.

* :class:`WorkerPool` runs jobs (a function of this package and its arguments, pickled)
  on a fixed number of worker processes.  :meth:`WorkerPool.submit` returns a
  :class:`concurrent.futures.Future` at once (``asyncio.wrap_future`` awaits it); the
  waiting is done by one dispatcher thread per worker, which only sleeps in ``select``
  and unpickles the (small) answer.
* The workers are started as ``python -m mpeg4face.decoder.workers``: a fresh
  interpreter, never a fork of a process with threads or a GL context, and nothing of
  the caller's ``__main__`` is imported.
* :func:`shared_pool` is the process's one pool (started on first use, closed at
  exit), shared by the server's checks and every :class:`~.receiver.Receiver`.
* The jobs themselves are plain functions below: :func:`check_fdp_job` and
  :func:`personalise_job`.

Answers are pickles written by the worker's own code (the FDP's bytes only ever reach
the worker as a ``bytes`` argument).
"""
from __future__ import annotations

import atexit
import concurrent.futures
import os
import pickle
import queue
import select
import struct
import subprocess
import sys
import threading
import time

from .errors import InputError
from .limits import FDP_WORKERS, MAX_WORKER_BYTES

__all__ = ["WorkerPool", "WorkerError", "WorkerTimeout", "shared_pool", "check_fdp_job", "personalise_job"]

#: jobs waiting for a worker, and the bytes of their arguments, beyond which a new job
#: is refused at once (each waiting job holds its FDP blob)
MAX_QUEUED_JOBS = 64
MAX_QUEUED_JOB_BYTES = 256 << 20
#: the largest answer a worker may send back (a personalised head and rig are ~10 MB)
MAX_ANSWER_BYTES = 512 << 20
#: CPU niceness of a worker (the event loops that relay and decode come first)
WORKER_NICENESS = 5
_LEN = struct.Struct(">Q")


class WorkerError(InputError):
    """A job that did not finish: its worker crashed, ran out of memory or was busy."""


class WorkerTimeout(WorkerError):
    """A job over its time limit (its worker was killed)."""


class _Job:
    __slots__ = ("fn", "args", "timeout", "future", "size")

    def __init__(self, fn, args: tuple, timeout: float, future: concurrent.futures.Future, size: int):
        self.fn, self.args, self.timeout, self.future, self.size = fn, args, timeout, future, size


class _Worker:
    """One worker process and the thread that feeds it jobs."""

    def __init__(self, pool: "WorkerPool", index: int):
        self.pool, self.index = pool, index
        self.proc: subprocess.Popen | None = None
        self.started = 0
        self.thread = threading.Thread(target=self.run, name=f"{pool.name}-worker-{index}", daemon=True)

    def spawn(self) -> None:
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                   PYTHONDONTWRITEBYTECODE="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "mpeg4face.decoder.workers", str(self.pool.memory)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     env=env, close_fds=True, start_new_session=True)
        self.started += 1

    def kill(self) -> None:
        p, self.proc = self.proc, None
        if p is None:
            return
        try:
            p.kill()
        except OSError:
            pass
        for f in (p.stdin, p.stdout):
            try:
                f.close()
            except OSError:
                pass
        try:
            p.wait(2.0)
        except subprocess.TimeoutExpired:
            pass

    def run(self) -> None:
        pool = self.pool
        while True:
            job = pool.next_job()
            if job is None:
                self.kill()
                return
            if not job.future.set_running_or_notify_cancel():
                continue
            try:
                job.future.set_result(self.do(job))
            except BaseException as exc:        # noqa: BLE001 - every failure goes to the job's future
                job.future.set_exception(exc)
            job = None                          # its arguments (an FDP blob) are not kept while idle

    def do(self, job: _Job):
        if self.proc is None or self.proc.poll() is not None:
            self.kill()
            self.spawn()
        request = pickle.dumps((job.fn, job.args), protocol=pickle.HIGHEST_PROTOCOL)
        deadline = time.monotonic() + job.timeout
        try:
            self.proc.stdin.write(_LEN.pack(len(request)) + request)
            self.proc.stdin.flush()
            head = self.read(_LEN.size, deadline, job)
            (n,) = _LEN.unpack(head)
            if n > MAX_ANSWER_BYTES:
                raise WorkerError(f"a worker's answer of {n:,} bytes")
            status, value = pickle.loads(self.read(n, deadline, job))
        except WorkerError:
            self.kill()
            raise
        except (OSError, EOFError, pickle.UnpicklingError, ValueError) as exc:
            self.kill()
            raise WorkerError(f"the worker stopped ({type(exc).__name__}: it may have run out of memory)") from None
        if status == "ok":
            return value
        if status == "input":
            raise InputError(*value)
        if status == "memory":
            self.kill()                         # a fresh process for the next job
            raise WorkerError(f"the job needs more than {self.pool.memory >> 20:,} MB of memory")
        raise WorkerError(f"the job failed ({value})")

    def read(self, n: int, deadline: float, job: _Job) -> bytes:
        out = bytearray()
        fd = self.proc.stdout.fileno()
        while len(out) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise WorkerTimeout(f"took more than {job.timeout:g} s (the worker was stopped)")
            ready, _, _ = select.select([fd], [], [], min(left, 0.5))
            if not ready:
                continue
            chunk = os.read(fd, min(n - len(out), 1 << 20))
            if not chunk:
                raise EOFError
            out += chunk
        return bytes(out)


class WorkerPool:
    """A fixed number of worker processes with a hard time limit per job (module notes)."""

    def __init__(self, workers: int = FDP_WORKERS, memory: int = MAX_WORKER_BYTES, name: str = "mpeg4face"):
        """``workers``: processes; ``memory``: the address space of each (bytes)."""
        self.name = name
        self.memory = int(memory)
        self._queue: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._queued = 0
        self._queued_bytes = 0
        self._closed = False
        self._workers = [_Worker(self, i) for i in range(max(1, int(workers)))]
        self._started = False

    def start(self) -> "WorkerPool":
        """Start the workers now (their interpreters take a second to import numpy and
        the decoder), so that the first job does not wait for them."""
        with self._lock:
            if self._started or self._closed:
                return self
            self._started = True
            for w in self._workers:
                w.spawn()
                w.thread.start()
        for w in self._workers:              # what every job needs, imported once per worker
            self.submit(warm_job, timeout=60.0)
        return self

    @property
    def restarts(self) -> int:
        """Workers started beyond the first of each slot (kills, crashes)."""
        return sum(max(0, w.started - 1) for w in self._workers)

    def pids(self) -> list[int]:
        return [w.proc.pid for w in self._workers if w.proc is not None]

    def submit(self, fn, *args, timeout: float = 10.0) -> concurrent.futures.Future:
        """Run ``fn(*args)`` (a module-level function of this package) in a worker.
        The future's result is ``fn``'s, or it raises: :class:`InputError` (what ``fn``
        raised), :class:`WorkerTimeout`, :class:`WorkerError`."""
        if not getattr(fn, "__module__", "").startswith("mpeg4face."):
            raise ValueError("a worker runs functions of this package only")
        future: concurrent.futures.Future = concurrent.futures.Future()
        size = sum(len(a) for a in args if isinstance(a, (bytes, bytearray, memoryview)))
        with self._lock:
            closed = self._closed
            busy = self._queued >= MAX_QUEUED_JOBS or self._queued_bytes + size > MAX_QUEUED_JOB_BYTES
            if not closed and not busy:
                self._queued += 1
                self._queued_bytes += size
        if closed:
            future.set_exception(WorkerError("the worker pool is closed"))
        elif busy:
            future.set_exception(WorkerError(f"busy: {MAX_QUEUED_JOBS} jobs are waiting (try again later)"))
        else:
            if not self._started:
                self.start()
            self._queue.put(_Job(fn, args, float(timeout), future, size))
        return future

    def next_job(self) -> _Job | None:
        job = self._queue.get()
        if job is not None:
            with self._lock:
                self._queued -= 1
                self._queued_bytes -= job.size
        return job

    def close(self) -> None:
        """Stop the workers (jobs still waiting are cancelled)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        while True:
            try:
                job = self._queue.get_nowait()
            except queue.Empty:
                break
            if job is not None:
                job.future.cancel()
        for w in self._workers:
            self._queue.put(None)
            if not w.thread.is_alive():
                w.kill()


_SHARED: list = []
_SHARED_LOCK = threading.Lock()


def shared_pool() -> WorkerPool:
    """This process's pool (started on first use; closed at exit)."""
    with _SHARED_LOCK:
        if not _SHARED:
            pool = WorkerPool()
            _SHARED.append(pool)
            atexit.register(pool.close)
        return _SHARED[0]


# --------------------------------------------------------------------- the jobs
_GENERIC: dict = {}


def _generic():
    """The package's generic head and rig, loaded once per worker."""
    if not _GENERIC:
        from .face.head import load_generic_head
        from .face.rig import generic_rig

        _GENERIC["head"], _GENERIC["rig"] = load_generic_head(), generic_rig()
    return _GENERIC["head"], _GENERIC["rig"]


def warm_job() -> bool:
    """Import what the jobs need and load the generic head (once per worker)."""
    from .fdp import wire  # noqa: F401
    from .personalise import pipeline  # noqa: F401

    _generic()
    return True


def check_fdp_job(blob: bytes, source: str, max_pixels: int | None) -> str:
    """'' if ``blob`` reads as a complete FDP within the limits (``max_pixels`` per
    image), else why not (the server's check of a session header)."""
    from .fdp.wire import unpack_fdp

    try:
        unpack_fdp(blob, source, max_pixels=max_pixels)
        return ""
    except InputError as exc:
        return str(exc)


def personalise_job(blob: bytes, source: str, max_pixels: int | None, max_texture_side: int,
                    max_bytes: int | None = None, generic=None):
    """``(head, rig)`` for an FDP blob: the personalised head (its texture reduced to
    ``max_texture_side``) and its rig, or a substitute model and its table rig.
    ``max_bytes``: the memory budget of the pair (its arrays, measured), beyond which
    the face is refused; ``generic``: the generic head to start from (None: the
    package's)."""
    from .face.rig import FaceRig
    from .fdp.wire import unpack_fdp
    from .personalise.pipeline import personalise

    base, base_rig = _generic() if generic is None else (generic, None)
    fdp = unpack_fdp(blob, source, max_pixels=max_pixels)
    if fdp.is_substitute:           # the sender's own face, animated by its own tables
        from .personalise.substitute import substitute_model

        head, rig = substitute_model(fdp, base)
    else:
        head = personalise(base, fdp).head
        if base_rig is None:
            base_rig = FaceRig(base)
        rig = FaceRig(head, template=base_rig)
        rig.interpolation = fdp.fit
    reduce_texture(head, max_texture_side)
    if max_bytes is not None:
        used = footprint((head, rig))
        if used > max_bytes:
            raise InputError(f"the face takes {used / 2**20:,.0f} MB, more than a receiver's budget of "
                             f"{max_bytes / 2**20:,.0f} MB per participant", source)
    return head, rig


def footprint(obj, limit: int = 100_000) -> int:
    """Bytes held by the numpy arrays (and bytes) reachable from ``obj`` through
    containers, dataclasses and plain objects, each counted once."""
    import numpy as np

    seen: set = set()
    total, stack, visited = 0, [obj], 0
    while stack and visited < limit:
        o = stack.pop()
        if id(o) in seen or o is None or isinstance(o, (int, float, str, bool)):
            continue
        seen.add(id(o))
        visited += 1
        if isinstance(o, np.ndarray):
            base = o.base if isinstance(o.base, np.ndarray) else None
            if base is not None:
                stack.append(base)
            else:
                total += o.nbytes
        elif isinstance(o, (bytes, bytearray)):
            total += len(o)
        elif isinstance(o, dict):
            stack.extend(o.values())
        elif isinstance(o, (list, tuple, set, frozenset)):
            stack.extend(o)
        elif hasattr(o, "__dict__"):
            stack.extend(vars(o).values())
        elif hasattr(o, "__slots__"):
            stack.extend(getattr(o, k, None) for k in o.__slots__)
        else:
            import scipy.sparse as sp

            if sp.issparse(o):
                stack.extend((getattr(o, "data", None), getattr(o, "indices", None), getattr(o, "indptr", None)))
    return total


def reduce_texture(head, side: int) -> None:
    """Scale the head's texture atlas down to at most ``side`` pixels a side (what a
    receiver draws; texture coordinates are unchanged, being in [0, 1])."""
    import dataclasses

    tex = getattr(head, "texture", None)
    if tex is None or max(tex.atlas.shape[:2]) <= side:
        return
    import numpy as np
    from PIL import Image

    h, w = tex.atlas.shape[:2]
    k = side / max(h, w)
    small = Image.fromarray(np.ascontiguousarray(tex.atlas)).resize((max(1, round(w * k)), max(1, round(h * k))),
                                                                    Image.LANCZOS)
    head.texture = dataclasses.replace(tex, atlas=np.ascontiguousarray(np.asarray(small, np.uint8)))


# --------------------------------------------------------------------- the worker's side
def _serve(memory: int) -> None:
    try:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
    except (ImportError, ValueError, OSError):
        pass
    try:
        os.nice(WORKER_NICENESS)
    except OSError:
        pass
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr                 # nothing printed by a job reaches the answers
    while True:
        head = stdin.read(_LEN.size)
        if len(head) < _LEN.size:
            return
        (n,) = _LEN.unpack(head)
        fn, args = pickle.loads(stdin.read(n))
        try:
            answer = ("ok", fn(*args))
        except InputError as exc:
            answer = ("input", (exc.message, exc.source, exc.line, exc.column, exc.offset))
        except MemoryError:
            answer = ("memory", "")
        except Exception as exc:            # noqa: BLE001 - the job failed; the worker goes on
            answer = ("error", f"{type(exc).__name__}: {str(exc)[:300]}")
        try:
            data = pickle.dumps(answer, protocol=pickle.HIGHEST_PROTOCOL)
        except MemoryError:
            data = pickle.dumps(("memory", ""))
        except Exception as exc:            # noqa: BLE001 - an answer that does not pickle
            data = pickle.dumps(("error", f"unpicklable answer ({type(exc).__name__})"))
        stdout.write(_LEN.pack(len(data)) + data)
        stdout.flush()


if __name__ == "__main__":
    _serve(int(sys.argv[1]) if len(sys.argv) > 1 else MAX_WORKER_BYTES)
