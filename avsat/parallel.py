"""Fan grid computations out over any `concurrent.futures.Executor`.

Every grid computation in avsat takes ``executor=``. The grid's points are
split into chunks, each chunk is computed by a top-level (hence picklable)
function, and the results are put back in order. Each point's result
depends only on that point, never on which chunk it fell in, so a run with
an executor is identical, bit for bit, to the serial run.

Chunks are contiguous by default. With ``interleave=True`` chunk c of k
takes the points c, c + k, c + 2k, ...: every chunk then samples the whole
grid, so where the cost of a point follows its place on the grid (the
simulated maps: the points that take longest to settle sit together, at
low frequency and large amplitude) the chunks cost about the same, and
none is left running alone at the end. The simulators use it by default.

With an executor and no `chunk_size`, there are `per_worker` chunks per
worker (4 by default; the batched simulators take `BATCHES_PER_WORKER`),
submitted at once, so the executor hands each to the next worker that
comes free. `map_columns` is `map_chunks` for chunks whose results are
arrays over their points: a process or a cluster then moves a few arrays
per chunk rather than one Python object per point.

A `concurrent.futures.ProcessPoolExecutor` uses the cores of one machine. For
a cluster, pass ``dask.distributed.Client(...).get_executor()`` (install the
``avsat[distributed]`` extra); dask is never required.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Callable, Mapping, Sequence
    from concurrent.futures import Executor

    import numpy.typing as npt

    from .progress import CountingExecutor

__all__ = ["BATCHES_PER_WORKER", "executor_workers", "interleaved_chunks", "map_chunks",
           "map_columns", "split_chunks"]

#: Chunks per worker of the batched simulators (`avsat.simulate`'s fast
#: backend and `frequency_sweep`). A batch costs less per case the larger it
#: is (each chunk pays the per-period cost of its slowest case), so few; but
#: more than one, so that the executor hands work out as its workers come
#: free and a slow or busy worker does not hold the whole run's last chunk.
#: On the 200 x 200 benchmark map (`benchmarks/bench_scale.py`), 2 per worker
#: ran as fast as 1 on 2 processes and on a dask cluster, within the 5 %
#: spread between runs, and 4 per worker about 6 % slower.
BATCHES_PER_WORKER = 2


def executor_workers(executor: Executor | CountingExecutor | object) -> int:
    """How many chunks `executor` can run at once.

    Parameters
    ----------
    executor : concurrent.futures.Executor
        A `concurrent.futures` pool, or dask's ``Client.get_executor()`` (or
        the `dask.distributed.Client` itself).

    Returns
    -------
    int
        The pool's ``_max_workers`` when it has one. For dask, the total
        number of worker threads of the cluster, asked from its scheduler at
        the time of the call (the client's own machine may have far fewer
        cores than the cluster). Otherwise, and for a dask cluster with no
        worker yet, ``os.cpu_count()``.

    Examples
    --------
    >>> from concurrent.futures import ThreadPoolExecutor
    >>> with ThreadPoolExecutor(3) as pool:
    ...     executor_workers(pool)
    3
    """
    workers = getattr(executor, "_max_workers", None)
    if workers:
        return int(workers)
    client: Any = getattr(executor, "_client", executor)
    if callable(getattr(client, "scheduler_info", None)):
        try:
            # Older dask reports only the first few workers unless asked.
            info = client.scheduler_info(n_workers=-1)
        except TypeError:
            info = client.scheduler_info()
        threads = sum(int(worker.get("nthreads", 0))
                      for worker in info.get("workers", {}).values())
        if threads > 0:
            return threads
    return os.cpu_count() or 1


def split_chunks(
    n_items: int,
    *,
    executor: Executor | CountingExecutor | None = None,
    chunk_size: int | None = None,
    per_worker: int = 4,
) -> list[slice]:
    """Slices that cut ``range(n_items)`` into contiguous chunks.

    Parameters
    ----------
    n_items : int
        Number of grid points.
    executor : concurrent.futures.Executor, optional
        When given and `chunk_size` is not, about `per_worker` chunks per
        worker (`executor_workers`).
    chunk_size : int, optional
        Points per chunk.
    per_worker : int, optional
        Chunks per worker when `chunk_size` is not given (default 4).

    Returns
    -------
    list of slice

    Examples
    --------
    >>> split_chunks(10, chunk_size=4)
    [slice(0, 4, None), slice(4, 8, None), slice(8, 10, None)]
    """
    if per_worker < 1:
        raise ValueError(f"per_worker must be >= 1, got {per_worker}")
    if n_items <= 0:
        return []
    if chunk_size is None:
        if executor is None:
            chunk_size = n_items
        else:
            chunk_size = max(1, -(-n_items // (per_worker
                                               * executor_workers(executor))))
    chunk_size = int(chunk_size)
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    return [slice(start, min(start + chunk_size, n_items))
            for start in range(0, n_items, chunk_size)]


def interleaved_chunks(
    n_items: int,
    *,
    executor: Executor | CountingExecutor | None = None,
    chunk_size: int | None = None,
    per_worker: int = 4,
) -> list[slice]:
    """Strided slices that deal ``range(n_items)`` out to the chunks in turn.

    As many chunks as `split_chunks` would make, with the same sizes to
    within one point; chunk c of k is ``slice(c, n_items, k)``.

    Examples
    --------
    >>> interleaved_chunks(10, chunk_size=4)
    [slice(0, 10, 3), slice(1, 10, 3), slice(2, 10, 3)]
    """
    count = len(split_chunks(n_items, executor=executor, chunk_size=chunk_size,
                             per_worker=per_worker))
    return [slice(start, n_items, count) for start in range(count)]


def _chunk_parts(function, arrays, executor, chunk_size, args, interleave,
                 per_worker):
    """``(parts, slices, n_items)``: `function` applied to each chunk."""
    arrays = [np.asarray(a) for a in arrays]
    n_items = len(arrays[0]) if arrays else 0
    if any(len(a) != n_items for a in arrays):
        raise ValueError("arrays must all have the same length")
    chunks = interleaved_chunks if interleave else split_chunks
    slices = chunks(n_items, executor=executor, chunk_size=chunk_size,
                    per_worker=per_worker)
    if executor is None:
        parts = [function(*(a[s] for a in arrays), *args) for s in slices]
    else:
        futures = [executor.submit(function, *(a[s] for a in arrays), *args)
                   for s in slices]
        parts = [future.result() for future in futures]
    return parts, slices, n_items


def map_chunks(
    function: Callable[..., Sequence[Any]],
    arrays: Sequence[npt.ArrayLike],
    *,
    executor: Executor | CountingExecutor | None = None,
    chunk_size: int | None = None,
    args: tuple[Any, ...] = (),
    interleave: bool = False,
    per_worker: int = 4,
) -> list[Any]:
    """Apply ``function(*chunk_arrays, *args)`` to chunks of aligned 1-D arrays.

    Parameters
    ----------
    function : callable
        Top-level function (picklable for process pools). It receives the
        chunk of each array in `arrays`, then `args`, and returns a list (or
        1-D sequence) with one result per point of the chunk.
    arrays : sequence of array_like
        Aligned 1-D arrays of equal length: the flattened grid.
    executor : concurrent.futures.Executor, optional
        None runs serially in this process.
    chunk_size : int, optional
        Points per chunk; see `split_chunks`.
    args : tuple, optional
        Extra arguments passed to every call (e.g. the model).
    interleave : bool, optional
        Deal the points out in turn (`interleaved_chunks`) instead of in
        contiguous runs (`split_chunks`); the results are in grid order
        either way.
    per_worker : int, optional
        Chunks per worker of `executor` when `chunk_size` is not given
        (default 4). The executor hands them out as its workers come free.

    Returns
    -------
    list
        One result per point, in grid order.

    See Also
    --------
    map_columns : the same for results that are arrays over the points.

    Examples
    --------
    >>> import numpy as np
    >>> from concurrent.futures import ThreadPoolExecutor
    >>> with ThreadPoolExecutor(2) as pool:
    ...     out = map_chunks(np.add, [np.arange(5), np.ones(5)], executor=pool,
    ...                      chunk_size=2)
    >>> [float(v) for v in out]
    [1.0, 2.0, 3.0, 4.0, 5.0]
    """
    parts, slices, n_items = _chunk_parts(function, arrays, executor, chunk_size,
                                          args, interleave, per_worker)
    results: list[Any] = [None] * n_items
    for part, where in zip(parts, slices, strict=True):
        results[where] = list(part)
    return results


def map_columns(
    function: Callable[..., Mapping[str, npt.ArrayLike]],
    arrays: Sequence[npt.ArrayLike],
    *,
    executor: Executor | CountingExecutor | None = None,
    chunk_size: int | None = None,
    args: tuple[Any, ...] = (),
    interleave: bool = False,
    per_worker: int = 4,
) -> dict[str, npt.NDArray[Any]]:
    """`map_chunks` for a function whose result is a table of arrays.

    Where each point's result is a few numbers, a chunk returns them as
    columns: a dict of arrays whose first axis runs over the chunk's points.
    A process or a cluster then moves a handful of arrays per chunk, where a
    list of per-point tuples of numpy scalars costs about 0.1 ms per point
    to pickle and unpickle (more than the simulation of many points).

    Parameters
    ----------
    function : callable
        Top-level function; as for `map_chunks`, but it returns a dict of
        arrays, each of length the chunk's number of points along its first
        axis, with the same keys, trailing shapes and dtypes for every chunk.
    arrays, executor, chunk_size, args, interleave, per_worker
        As for `map_chunks`.

    Returns
    -------
    dict of ndarray
        Each column over the whole grid, in grid order; empty for an empty
        grid.

    Examples
    --------
    >>> import numpy as np
    >>> from concurrent.futures import ThreadPoolExecutor
    >>> def table(x):
    ...     return {"square": x**2, "pair": np.stack([x, -x], axis=1)}
    >>> with ThreadPoolExecutor(2) as pool:
    ...     out = map_columns(table, [np.arange(5.0)], executor=pool, chunk_size=2,
    ...                       interleave=True)
    >>> out["square"].tolist(), out["pair"].shape
    ([0.0, 1.0, 4.0, 9.0, 16.0], (5, 2))
    """
    parts, slices, n_items = _chunk_parts(function, arrays, executor, chunk_size,
                                          args, interleave, per_worker)
    if not parts:
        return {}
    first = {key: np.asarray(value) for key, value in parts[0].items()}
    columns = {key: np.empty((n_items, *value.shape[1:]), dtype=value.dtype)
               for key, value in first.items()}
    for part, where in zip(parts, slices, strict=True):
        if set(part) != set(columns):
            raise ValueError("every chunk must return the same columns")
        for key, value in part.items():
            columns[key][where] = value
    return columns
