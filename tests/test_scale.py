"""Every grid computation fans out over any Executor, bit for bit.

A `concurrent.futures.ProcessPoolExecutor` and, where dask is installed, a
`dask.distributed.LocalCluster` of two worker processes (through
``client.get_executor()``) give exactly the serial result for each grid
function: the harmonic-balance maps, the exact-orbit maps, the simulated
maps and the platoon sweeps (cascade and simulation).
"""

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from avsat import Platoon, frequency_response, periodic_orbit_response
from avsat.parallel import executor_workers, split_chunks
from avsat.scenarios import default_model, misjudged_model, mixed_platoon
from avsat.simulate import simulated_frequency_response

HZ = 2 * np.pi
BOTH = default_model(accel=True, velocity=True)


def _response_arrays(result):
    """The per-point arrays of a result, by name."""
    if hasattr(result, "vehicle_response"):           # PlatoonResponse
        names = ["amplitude", "response", "vehicle_response", "accel_amplitude",
                 "n_branches", *result.extra]
    else:                                              # NonlinearFrequencyResponse
        names = ["complex", "multivalued", *result.extra]
        if result.converged is not None:
            names.append("converged")
    return {name: np.asarray(getattr(result, name)) for name in names}


def _assert_identical(serial, fanned):
    expected, got = _response_arrays(serial), _response_arrays(fanned)
    assert expected.keys() == got.keys()
    for name, value in expected.items():
        if value.dtype.kind in "fc":
            assert np.array_equal(value, got[name], equal_nan=True), name
        else:
            assert np.array_equal(value, got[name]), name


def _idf_map(executor):
    return frequency_response(BOTH, HZ * np.linspace(0.1, 0.5, 9), [0.5, 8.0, 30.0],
                              executor=executor, chunk_size=4)


def _didf_map(executor):
    model = default_model(accel=True).replace(velocity_limits=(-18.0, 2.0))
    return frequency_response(model, HZ * np.linspace(0.1, 0.5, 7), [1.0, 20.0],
                              method="didf", executor=executor, chunk_size=3)


def _orbit_map(executor):
    return periodic_orbit_response(default_model(accel=True), HZ * np.array([0.1, 0.3]),
                                   [1.0, 20.0], seeds="rest", executor=executor,
                                   chunk_size=1)


def _simulated_map(executor):
    return simulated_frequency_response(BOTH, HZ * np.array([0.1, 0.2, 0.4]),
                                        [5.0, 20.0], executor=executor, chunk_size=2,
                                        steps_per_period=64, max_periods=40)


def _platoon_cascade(executor):
    platoon, omega, amplitude = mixed_platoon(num=8)
    return platoon.amplitude_profile(omega, amplitude, method="idf",
                                     executor=executor, chunk_size=3)


def _platoon_simulation(executor):
    platoon = Platoon([misjudged_model(), default_model(accel=True, velocity=True,
                                                        actuation_delay=0.2)])
    return platoon.amplitude_profile(HZ * np.array([0.1, 0.2, 0.3]), 2.0,
                                     method="simulation", executor=executor,
                                     chunk_size=2, steps_per_period=64,
                                     max_periods=40)


GRID_FUNCTIONS = {
    "frequency_response idf": _idf_map,
    "frequency_response didf": _didf_map,
    "periodic_orbit_response": _orbit_map,
    "simulated_frequency_response": _simulated_map,
    "platoon cascade": _platoon_cascade,
    "platoon simulation": _platoon_simulation,
}

# Grid functions whose own test files lack a process-pool test.
PROCESS_POOL = ["frequency_response didf", "periodic_orbit_response",
                "platoon simulation"]


@pytest.fixture(scope="module")
def serial_results():
    return {}


def _serial(name, cache):
    if name not in cache:
        cache[name] = GRID_FUNCTIONS[name](None)
    return cache[name]


@pytest.mark.parametrize("name", PROCESS_POOL)
def test_process_pool_equals_serial(name, serial_results):
    with ProcessPoolExecutor(2) as pool:
        fanned = GRID_FUNCTIONS[name](pool)
    _assert_identical(_serial(name, serial_results), fanned)


@pytest.fixture(scope="module")
def dask_executor():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster) as client:
        client.wait_for_workers(2)
        yield client.get_executor()


@pytest.mark.parametrize("name", list(GRID_FUNCTIONS))
def test_dask_local_cluster_equals_serial(name, dask_executor, serial_results):
    fanned = GRID_FUNCTIONS[name](dask_executor)
    _assert_identical(_serial(name, serial_results), fanned)


def test_dask_default_chunks_follow_the_cluster(dask_executor):
    """The default chunking counts the cluster's worker threads (2 here), not
    the client machine's cores."""
    assert executor_workers(dask_executor) == 2
    assert len(split_chunks(80, executor=dask_executor)) == 8
