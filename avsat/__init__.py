"""avsat: automated-vehicle car-following with acceleration and speed limits.

A python-control toolbox for the nonlinear oscillatory response of an
automated vehicle (AV) whose acceleration and speed saturate, by describing
functions (DF), incremental-input DFs and nonlinear simulation, after Li &
Zhou, Transportation Research Part B 201 (2025) 103315.

Public API
----------
Saturation
    Saturation nonlinearity; a `control.DescribingFunctionNonlinearity` with
    exact DF, dN/dA and incremental-input DF for asymmetric limits.
SaturatedLoop, SaturationBlock, DelayBlock
    Any AV loop composed from python-control LTI blocks, saturations and
    delays, connected by signal name; every method reads its compiled view.
CarFollowingModel
    The seed's car-following loop as a SaturatedLoop, with actuator lag,
    feed-forward and jerk limits: transfer function, linear and nonlinear
    python-control systems, numpy evaluation.
NonlinearFrequencyResponse
    Amplitude-dependent frequency response with ``.plot()``.
oscillation_candidates, OscillationCandidate
    Every forced-oscillation candidate of the harmonic balance, with its
    incremental-DF stability verdict.
incremental_locus, locus_plot, winding_number, delay_margin
    The open-loop incremental frequency response and its -1 test.
limit_cycles, LimitCycle
    Self-sustained oscillations of the unforced loop (with delay), on any
    loop (`avsat.cyclebalance` where the saturations are not a chain).
frequency_response, string_stability, StringStability
    F = p / p_lead by the 'linear', 'idf', 'didf' (bias-aware, for
    asymmetric limits; `avsat.didf`) and 'df_approx' methods on an
    (R, omega) grid, and the verdict max |F| <= 1.
periodic_orbits, PeriodicOrbit, periodic_orbit_response, primary_orbit, match_candidates
    Exact periodic orbits of the saturated loop (shooting on the exact
    piecewise-linear flow) with Floquet multipliers; their grid response.
simulate_sinusoid, simulated_frequency_response, frequency_sweep, SimulatedSteadyState
    Nonlinear simulation of the same block table (batched fast RK4 with
    switch-split steps and the exact delay, or control.input_output_response),
    run to a detected periodic steady state; coexisting states; sweeps.
Platoon, PlatoonResponse, PlatoonBranch, PlatoonStringStability
    Strings of heterogeneous AVs: chained InterconnectedSystem, linear
    products, the DF cascade with its branches, whole-platoon simulation,
    amplitude profiles and their string-stability verdict.

Submodules ``avsat.scenarios`` (the seed's settings) and ``avsat.plots``
(figures) are imported with the package; ``avsat.reproduce`` makes the study.
"""

__version__ = "0.1.0"

from . import plots as plots  # submodules users reach as avsat.plots, ...
from . import scenarios as scenarios
from .balance import OscillationCandidate, oscillation_candidates
from .loop import DelayBlock, SaturatedLoop, SaturationBlock
from .lti_stability import LinearStability, linear_stability
from .model import Block, CarFollowingModel
from .nonlinear import BiasAwareDF, DualInputDF, Saturation
from .orbits import (
    PeriodicOrbit,
    match_candidates,
    periodic_orbit_response,
    periodic_orbits,
    primary_orbit,
)
from .platoon import Platoon
from .platoon_response import PlatoonBranch, PlatoonResponse, PlatoonStringStability
from .response import (
    NonlinearFrequencyResponse,
    StringStability,
    frequency_response,
    string_stability,
)
from .simulate import (
    SimulatedSteadyState,
    frequency_sweep,
    simulate_sinusoid,
    simulated_frequency_response,
)
from .stability import (
    LimitCycle,
    delay_margin,
    incremental_locus,
    limit_cycles,
    locus_plot,
    winding_number,
)

__all__ = [
    "BiasAwareDF",
    "Block",
    "CarFollowingModel",
    "DelayBlock",
    "DualInputDF",
    "LimitCycle",
    "LinearStability",
    "NonlinearFrequencyResponse",
    "OscillationCandidate",
    "PeriodicOrbit",
    "Platoon",
    "PlatoonBranch",
    "PlatoonResponse",
    "PlatoonStringStability",
    "SaturatedLoop",
    "Saturation",
    "SaturationBlock",
    "SimulatedSteadyState",
    "StringStability",
    "__version__",
    "delay_margin",
    "frequency_response",
    "frequency_sweep",
    "incremental_locus",
    "limit_cycles",
    "linear_stability",
    "locus_plot",
    "match_candidates",
    "oscillation_candidates",
    "periodic_orbit_response",
    "periodic_orbits",
    "primary_orbit",
    "simulate_sinusoid",
    "simulated_frequency_response",
    "string_stability",
    "winding_number",
]
