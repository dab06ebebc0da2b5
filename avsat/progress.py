"""Progress of long runs: a tqdm bar on stderr, and an executor that advances it.

Library calls show progress only when asked (``progress=True`` on the
simulations, the sweeps and the exact-orbit grids); the command line shows
it unless ``--quiet``. The bar is tqdm's plain-text bar (it also renders in
Jupyter, as text on stderr, without needing ipywidgets), on one line that
reads ``<what> <done>/<total> <unit>s``, then the bar and the elapsed and
remaining times.

Counting finished chunks works the same with or without a pool:
`CountingExecutor` wraps a `concurrent.futures.Executor` (or runs each
chunk inline when there is none), and every finished chunk advances the bar
by its number of cases. `avsat.parallel.map_chunks` gives identical results
with any executor, so a run with a bar equals the run without.
"""

import sys
import threading
from concurrent.futures import Future

from .parallel import executor_workers

__all__ = ["CountingExecutor", "ProgressBar"]


class ProgressBar:
    """A tqdm bar on stderr, or nothing when disabled.

    Parameters
    ----------
    total : int
        Number of units of work.
    desc : str
        What is counted, shown before the count (e.g. ``'avsat: simulated'``).
    unit : str, optional
        Singular name of a unit; the count reads ``done/total units``.
    enabled : bool, optional
        False gives a bar that does nothing (and imports nothing).
    ticking : bool, optional
        Redraw every second from a thread, so that a step that reports
        nothing until it ends still shows its elapsed time.

    Examples
    --------
    >>> with ProgressBar(3, "avsat: simulated", "case", enabled=False) as bar:
    ...     bar(2)
    ...     bar.update(1)
    >>> bar.done
    3
    """

    def __init__(self, total, desc, unit="case", *, enabled=True, ticking=False):
        self.total, self.done = int(total), 0
        self._bar = self._stop = None
        if not enabled:
            return
        from tqdm import tqdm

        self._bar = tqdm(total=self.total, desc=desc, file=sys.stderr, leave=True,
                         dynamic_ncols=True,
                         bar_format="{desc} {n_fmt}/{total_fmt} " + unit
                                    + "s |{bar}| [{elapsed}<{remaining}]")
        if ticking:
            self._stop = threading.Event()
            threading.Thread(target=self._tick, daemon=True).start()

    def _tick(self):
        while not self._stop.wait(1.0):
            self._bar.refresh()

    def update(self, count=1):
        """Advance by `count` units."""
        self.done += int(count)
        if self._bar is None:
            return
        if self.done < self.total:
            self._bar.update(int(count))
        else:
            # drawn once, by close(): tqdm would draw the full bar twice
            self._bar.n = self.done

    __call__ = update

    def set_description(self, text):
        """Replace the text before the count."""
        if self._bar is not None:
            self._bar.set_description_str(text)

    def close(self):
        """Stop the ticking thread and leave the bar's last state on stderr."""
        if self._stop is not None:
            self._stop.set()
        if self._bar is not None:
            self._bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()


class CountingExecutor:
    """An executor (a pool, or inline) whose finished chunks advance a bar.

    Parameters
    ----------
    pool : concurrent.futures.Executor or None
        Where the chunks run; None runs each one at once, in this process
        (the serial result).
    bar : callable
        Called with the number of cases of each finished chunk (a
        `ProgressBar`).
    cases_per_point : int, optional
        Cases per element of a chunk's first argument (e.g. the frequencies
        of a sweep per amplitude).
    workers : int, optional
        Chunks that can run at once without a pool (read by
        `avsat.parallel.executor_workers`).

    Examples
    --------
    >>> from avsat.parallel import map_chunks
    >>> counted = []
    >>> pool = CountingExecutor(None, counted.append)
    >>> map_chunks(lambda x: [int(2 * v) for v in x], [[1, 2, 3]], executor=pool,
    ...            chunk_size=2)
    [2, 4, 6]
    >>> counted
    [2, 1]
    """

    def __init__(self, pool, bar, *, cases_per_point=1, workers=1):
        self._pool, self._bar = pool, bar
        self._cases_per_point = int(cases_per_point)
        self._max_workers = executor_workers(pool) if pool is not None else workers

    def submit(self, function, *args, **kwargs):
        if self._pool is not None:
            future = self._pool.submit(function, *args, **kwargs)
        else:
            future = Future()
            try:
                future.set_result(function(*args, **kwargs))
            except BaseException as error:
                future.set_exception(error)
        size = len(args[0]) if args and hasattr(args[0], "__len__") else 1
        future.add_done_callback(
            lambda _future: self._bar(size * self._cases_per_point))
        return future
