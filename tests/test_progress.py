"""Tests of avsat.progress: tqdm bars on stderr, counted chunks, same results."""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numpy.testing import assert_array_equal

from avsat import periodic_orbit_response
from avsat.parallel import executor_workers, map_chunks
from avsat.progress import CountingExecutor, ProgressBar
from avsat.scenarios import default_model


def test_bar_reads_done_over_total_units(capsys):
    with ProgressBar(5, "avsat: simulated") as bar:
        bar(2)
        bar.update(3)
    err = capsys.readouterr().err
    assert "avsat: simulated 5/5 cases" in err
    assert bar.done == 5


def test_disabled_bar_prints_nothing(capsys):
    with ProgressBar(5, "avsat: simulated", enabled=False) as bar:
        bar(5)
    assert capsys.readouterr().err == ""
    assert bar.done == 5


def test_counting_executor_counts_every_case_with_or_without_a_pool():
    def double(values, factor):
        return [factor * v for v in values]

    data = [np.arange(7)]
    serial = map_chunks(double, data, chunk_size=3, args=(2,))
    for pool in (None, ThreadPoolExecutor(2)):
        counted = []
        executor = CountingExecutor(pool, counted.append, cases_per_point=10)
        assert map_chunks(double, data, executor=executor, chunk_size=3,
                          args=(2,)) == serial
        assert sorted(counted) == [10, 30, 30]
        assert executor_workers(executor) == (1 if pool is None else 2)
        if pool is not None:
            pool.shutdown()


def test_exact_orbit_grid_with_progress_equals_the_silent_one(capsys):
    model = default_model(accel=True)
    w = 2 * np.pi * np.array([0.1, 0.3])
    quiet = periodic_orbit_response(model, w, [1.0, 20.0], seeds="rest")
    assert capsys.readouterr().err == ""
    loud = periodic_orbit_response(model, w, [1.0, 20.0], seeds="rest", progress=True)
    assert "avsat: exact orbits 4/4 points" in capsys.readouterr().err
    assert_array_equal(loud.complex, quiet.complex)
