"""One executor for trials, sweep points and control runs.

``sequential`` runs in this process; ``local`` starts a Dask LocalCluster of
processes on this machine; ``distributed`` connects to a running Dask scheduler
(``tcp://host:port``). Work items are plain picklable callables with arguments;
results come back in input order. Progress is a rich bar unless ``quiet``.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from .errors import EelromError

#: environment of local Dask workers: one thread per BLAS/OpenMP library (each worker is one
#: task at a time), glibc's malloc left to its defaults (see Executor._get_client)
WORKER_ENVIRON = {"OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1}


@contextmanager
def progress_bar(total: int, description: str, quiet: bool = False) -> Iterator[Callable[[int], None]]:
    """Yields ``advance(n)``; draws nothing when ``quiet`` or ``total`` is 0.

    On a terminal it is a live bar. Otherwise (a log file of a long run, a batch job) a bar
    would appear only when the stage ends, so each completed item prints one line instead:
    ``22:41:07 control: 12/241 done, 1.4 h elapsed, about 18 h left``.
    """
    if quiet or total == 0:
        yield lambda n=1: None
        return
    from rich.console import Console

    if not Console().is_terminal:
        yield _line_progress(total, description)
        return
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn()]
    with Progress(*columns, transient=False) as prog:
        task = prog.add_task(description, total=total)
        yield lambda n=1: prog.advance(task, n)


def _line_progress(total: int, description: str) -> Callable[[int], None]:
    """``advance(n)`` that prints a time-stamped line of the count done, the time taken and a linear estimate left."""
    import time

    t0, done = time.monotonic(), [0]

    def advance(n: int = 1) -> None:
        done[0] += n
        took = time.monotonic() - t0
        left = took / done[0] * (total - done[0])
        tail = f", about {format_duration(left)} left" if done[0] < total else ""
        print(f"{time.strftime('%H:%M:%S')} {description}: {done[0]}/{total} done, {format_duration(took)} elapsed{tail}",
              flush=True)

    return advance


def format_duration(seconds: float) -> str:
    """'42 s', '12 min', '3.4 h'."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class Executor:
    """Maps a function over items sequentially or on Dask workers."""

    def __init__(self, kind: str = "sequential", workers: int = 2, scheduler: str | None = None,
                 quiet: bool = False):
        if scheduler:
            kind = "distributed"
        if kind not in ("sequential", "local", "distributed"):
            raise EelromError(f"executor '{kind}' is not one of sequential, local, distributed")
        if kind == "distributed" and not scheduler:
            raise EelromError("the distributed executor needs --scheduler tcp://host:port")
        self.kind, self.workers, self.scheduler, self.quiet = kind, workers, scheduler, quiet
        self._client = None
        self._cluster = None

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _get_client(self):
        if self._client is None:
            from distributed import Client, LocalCluster

            if self.kind == "local":
                import dask

                # Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in its workers, which fixes glibc's
                # mmap threshold at 128 KiB: every FEM step's large arrays then come fresh from the
                # kernel, page-faulting on every step
                with dask.config.set({"distributed.nanny.pre-spawn-environ": WORKER_ENVIRON}):
                    # ":0": a free port for the scheduler's HTTP server, which it starts even without a
                    # dashboard (None means 8787, and a warning when another run holds that port)
                    self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                                 dashboard_address=":0", silence_logs=40)
                self._client = Client(self._cluster)
            else:
                try:
                    self._client = Client(self.scheduler, timeout="10s")
                except (OSError, TimeoutError) as exc:
                    raise EelromError(f"cannot reach the Dask scheduler at {self.scheduler}: {exc}") from None
        return self._client

    def check_shared_path(self, path: str | Path) -> None:
        """On a cluster, every worker must see the store directory."""
        if self.kind != "distributed":
            return
        path = str(Path(path).resolve())
        seen = self._get_client().run(os.path.isdir, path)
        missing = [w for w, ok in seen.items() if not ok]
        if missing:
            raise EelromError(f"the store {path} is not visible on {len(missing)} worker(s) "
                              f"(e.g. {missing[0]}); put it on a filesystem every worker mounts")

    def map(self, fn: Callable[..., Any], items: Sequence[tuple], description: str = "working") -> list[Any]:
        """``[fn(*args) for args in items]``, in order, with a progress bar."""
        items = list(items)
        if not items:
            return []
        with progress_bar(len(items), description, self.quiet) as advance:
            if self.kind == "sequential" or len(items) == 1 and self.kind != "distributed":
                out = []
                for args in items:
                    out.append(fn(*args))
                    advance(1)
                return out
            from distributed import as_completed
            from distributed.scheduler import KilledWorker

            client = self._get_client()
            futures = [client.submit(fn, *args, pure=False) for args in items]
            index = {f.key: i for i, f in enumerate(futures)}
            results: list[Any] = [None] * len(items)
            try:
                for fut in as_completed(futures):
                    try:
                        results[index[fut.key]] = fut.result()
                    except KilledWorker:
                        raise EelromError(f"{description}: a worker died while running a job (killed, or out of "
                                          f"memory) and the scheduler gave up on it; the complete artifacts "
                                          f"are kept, rerun to resume") from None
                    advance(1)
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
            return results

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None
