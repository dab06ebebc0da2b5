"""Tests of avsat.parallel: chunked fan-out equals the serial run."""

import os
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

from avsat.parallel import executor_workers, map_chunks, map_columns, split_chunks


def _square_plus(x, y, offset):
    return list(x**2 + y + offset)


def test_split_chunks():
    assert split_chunks(0) == []
    assert split_chunks(5) == [slice(0, 5)]
    assert [s.stop - s.start for s in split_chunks(10, chunk_size=3)] == [3, 3, 3, 1]
    with ThreadPoolExecutor(2) as pool:
        assert len(split_chunks(80, executor=pool)) == 8
    with pytest.raises(ValueError, match="chunk_size"):
        split_chunks(4, chunk_size=0)


def test_map_chunks_serial_thread_process_identical():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=101), rng.normal(size=101)
    serial = map_chunks(_square_plus, [x, y], args=(0.5,))
    with ThreadPoolExecutor(2) as pool:
        threaded = map_chunks(_square_plus, [x, y], args=(0.5,), executor=pool)
    with ProcessPoolExecutor(2) as pool:
        processed = map_chunks(_square_plus, [x, y], args=(0.5,), executor=pool,
                               chunk_size=7)
    assert serial == threaded == processed
    assert len(serial) == 101


def _table(x, y, offset):
    return {"sum": x + y + offset, "pair": np.stack([x, y], axis=1),
            "sign": x > 0}


def test_map_columns_serial_thread_process_identical():
    """Columns come back in grid order, whatever the chunks and executor."""
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=101), rng.normal(size=101)
    expected = _table(x, y, 0.5)
    with ThreadPoolExecutor(2) as threads, ProcessPoolExecutor(2) as processes:
        runs = [map_columns(_table, [x, y], args=(0.5,)),
                map_columns(_table, [x, y], args=(0.5,), executor=threads,
                            chunk_size=10),
                map_columns(_table, [x, y], args=(0.5,), executor=processes,
                            chunk_size=7, interleave=True)]
    for run in runs:
        assert set(run) == set(expected)
        for key, value in expected.items():
            assert run[key].dtype == value.dtype
            assert np.array_equal(run[key], value)


def test_map_columns_empty_grid_and_mismatched_chunks():
    assert map_columns(_table, [np.ones(0), np.ones(0)], args=(0,)) == {}

    def uneven(x):
        return {"a": x} if x[0] == 0 else {"b": x}

    with pytest.raises(ValueError, match="same columns"):
        map_columns(uneven, [np.arange(4.0)], chunk_size=2)


def test_map_chunks_length_mismatch():
    with pytest.raises(ValueError, match="same length"):
        map_chunks(_square_plus, [np.ones(3), np.ones(4)], args=(0,))


def test_executor_workers_of_standard_pools():
    with ThreadPoolExecutor(3) as pool:
        assert executor_workers(pool) == 3
    with ProcessPoolExecutor(2) as pool:
        assert executor_workers(pool) == 2

    class Bare:
        """An executor that says nothing about its size."""

    assert executor_workers(Bare()) == (os.cpu_count() or 1)


def test_executor_workers_of_a_dask_cluster_counts_its_threads():
    """A cluster of 3 workers x 2 threads has 6 slots, whatever this machine has."""
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=3, threads_per_worker=2, processes=False,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster) as client:
        client.wait_for_workers(3)
        executor = client.get_executor()
        assert not hasattr(executor, "_max_workers")
        assert executor_workers(executor) == 6
        assert executor_workers(client) == 6
        # The chunking follows: four chunks per thread.
        assert len(split_chunks(240, executor=executor)) == 24
