"""Where a sweep's tasks run: in this process, local worker processes, or a Dask cluster."""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable

from fleet.apps.sweep.tasks import Task, _base_row, _error_text, _finish_row, _is_interrupt

TaskFn = Callable[[Task], dict]  # a task -> its results row


def _crash_row(task: Task, error: str) -> dict:
    row = _base_row(task)
    row["error"] = error
    return _finish_row(row, None, None, time.perf_counter(), task.engine)


class _SigintGuard:
    """For the duration of the block (main thread only) a SIGINT is noted in ``hit``. ``defer``:
    it is held, and raised as KeyboardInterrupt when the block ends (a row being written is written
    whole). Else it raises KeyboardInterrupt at once as usual, and is noted all the same: a Ctrl-C
    that lands in code that turns it into another error is still a Ctrl-C (seen in a proof run:
    numba's unboxing of a `np.random.Generator` reads its bit generator's ``ctypes``, and the
    interrupt there came back as "AttributeError: 'PCG64' object has no attribute 'ctypes'", a
    crashed row, and the sweep went on to exit 0)."""

    def __init__(self, *, defer: bool) -> None:
        self.defer = defer
        self.old = None
        self.installed = False
        self.hit = False

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            def note(signum, frame):  # noqa: ARG001
                self.hit = True
                if not self.defer:
                    raise KeyboardInterrupt

            self.old = signal.signal(signal.SIGINT, note)
            self.installed = True
        return self

    def __exit__(self, *exc):
        import signal

        if self.installed:  # (the old handler is None when C code had set it: then the default)
            signal.signal(signal.SIGINT, signal.SIG_DFL if self.old is None else self.old)
            self.installed = False
            if self.defer and self.hit and exc[0] is None:
                raise KeyboardInterrupt
        return False


def _run_serial(tasks: list[Task], fn: TaskFn, emit: Callable[[Task, dict], None]) -> None:
    with _SigintGuard(defer=False) as sig:
        for t in tasks:
            try:
                row = fn(t)
            except Exception as exc:  # noqa: BLE001
                if sig.hit or _is_interrupt(exc):
                    raise KeyboardInterrupt from exc
                row = _crash_row(t, _error_text(exc))
            if sig.hit:  # a Ctrl-C that the task turned into an error row: not a whole row
                raise KeyboardInterrupt
            emit(t, row)


def _pool(workers: int):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))


def _run_pool(tasks: list[Task], fn: TaskFn, emit: Callable[[Task, dict], None], jobs: int) -> None:
    """Local worker processes, at most 2 x jobs tasks in flight; survives a worker's death."""
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(reversed(tasks))
    window = 2 * jobs
    suspects: list[Task] = []
    ex = _pool(jobs)
    inflight: dict = {}
    sig = _SigintGuard(defer=False).__enter__()
    try:
        while queue or inflight:
            while queue and len(inflight) < window:
                t = queue.pop()
                inflight[ex.submit(fn, t)] = t
            done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            broken = False
            for f in done:
                t = inflight.pop(f)
                try:
                    row = f.result()
                except BrokenProcessPool:
                    broken = True
                    suspects.append(t)
                    continue
                except Exception as exc:  # noqa: BLE001 - fn raised: a crashed row
                    row = _crash_row(t, _error_text(exc))
                if sig.hit:  # (a worker's row from a Ctrl-C sent to the process group)
                    raise KeyboardInterrupt
                emit(t, row)
            if broken:
                suspects.extend(inflight.values())
                inflight.clear()
                ex.shutdown(wait=True, cancel_futures=True)
                for t, row in _run_isolated(suspects, fn):  # one at a time: the killer is known
                    emit(t, row)
                suspects.clear()
                ex = _pool(jobs)
    finally:
        sig.__exit__(None, None, None)
        ex.shutdown(wait=False, cancel_futures=True)


def _run_isolated(tasks: list[Task], fn: TaskFn):
    """Run tasks one after another in a single worker process (a fresh one after each death)."""
    from concurrent.futures.process import BrokenProcessPool

    ex = _pool(1)
    try:
        for t in tasks:
            try:
                row = ex.submit(fn, t).result()
            except BrokenProcessPool:
                row = _crash_row(t, "the worker process died while running this task (segfault, os._exit or OOM)")
                ex.shutdown(wait=True)
                ex = _pool(1)
            except Exception as exc:  # noqa: BLE001
                row = _crash_row(t, _error_text(exc))
            yield t, row
    finally:
        ex.shutdown(wait=True)


def _run_dask(tasks: list[Task], fn: TaskFn, emit: Callable[[Task, dict], None], address: str) -> None:
    """Tasks on a Dask distributed scheduler; this process receives the rows and writes them."""
    from distributed import Client, as_completed

    client = Client(address, set_as_default=False)
    try:
        futs = {}
        for t in tasks:
            key = "fleet-sweep-" + hashlib.sha1(f"{t.id}|{time.time_ns()}".encode()).hexdigest()[:16]
            futs[client.submit(fn, t, key=key, pure=False)] = t
        for f in as_completed(list(futs), loop=client.loop):
            t = futs[f]
            try:
                row = f.result()
            except Exception as exc:  # noqa: BLE001 - includes KilledWorker
                row = _crash_row(t, _error_text(exc))
            emit(t, row)
            f.release()
    finally:
        client.close()
