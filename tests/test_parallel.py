"""Tests of avsat.parallel: chunked fan-out equals the serial run."""

import os
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

from avsat.parallel import (
    BATCHES_PER_WORKER,
    executor_workers,
    interleaved_chunks,
    map_chunks,
    map_columns,
    split_chunks,
)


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


def test_chunks_per_worker():
    with ThreadPoolExecutor(2) as pool:
        assert len(split_chunks(80, executor=pool, per_worker=2)) == 4
        assert len(interleaved_chunks(80, executor=pool, per_worker=1)) == 2
        with pytest.raises(ValueError, match="per_worker"):
            split_chunks(80, executor=pool, per_worker=0)
    # Without an executor there is one chunk, whatever per_worker says.
    assert split_chunks(80, per_worker=3) == [slice(0, 80)]
    with pytest.raises(ValueError, match="per_worker"):
        interleaved_chunks(80, per_worker=0)


class _Recording(ThreadPoolExecutor):
    """A thread pool that counts the chunks submitted to it."""

    def __init__(self, workers):
        super().__init__(workers)
        self.submitted = 0

    def submit(self, *args, **kwargs):
        self.submitted += 1
        return super().submit(*args, **kwargs)


def test_simulators_default_to_batches_per_worker():
    """The fast simulators hand BATCHES_PER_WORKER chunks to each worker; the
    platoon simulation one (its string takes the numpy step)."""
    from avsat.platoon import Platoon
    from avsat.scenarios import default_model
    from avsat.simulate import frequency_sweep, simulated_frequency_response

    model = default_model()
    with _Recording(2) as pool:
        simulated_frequency_response(model, [0.6, 1.2], [1.0, 2.0, 3.0, 4.0],
                                     executor=pool, max_periods=8,
                                     steps_per_period=32)
        assert pool.submitted == 2 * BATCHES_PER_WORKER
    with _Recording(2) as pool:
        frequency_sweep(model, [0.6, 1.2], [1.0, 2.0, 3.0, 4.0], executor=pool,
                        max_periods=8, steps_per_period=32)
        assert pool.submitted == 2 * BATCHES_PER_WORKER
    with _Recording(2) as pool:
        Platoon([model, model]).amplitude_profile(
            [0.6, 1.2, 1.8, 2.4], 1.0, method="simulation", executor=pool,
            max_periods=8, steps_per_period=32)
        assert pool.submitted == 2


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
