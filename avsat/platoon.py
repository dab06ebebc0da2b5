"""Platoons: strings of (heterogeneous) automated vehicles.

Vehicle 1 follows the leader ``p_lead = R sin(omega t)`` (``v_lead``,
``a_lead`` its derivatives); vehicle k follows vehicle k-1: vehicle k's
``(p_lead, v_lead, a_lead)`` are vehicle k-1's ``(p, v, a)``, its position,
its (saturated) speed and its realised acceleration. Every vehicle is any
`avsat.SaturatedLoop` (a `CarFollowingModel` is one) with its own blocks:
gains, limits, delays, actuator lags, feed-forward of ``a_lead``, jerk
limits may differ from vehicle to vehicle. A vehicle reads only the leader
signals its loop takes (`SaturatedLoop.exogenous_inputs`); a vehicle whose
loop has no ``v`` (or no ``a``) output cannot lead a follower that reads
``v_lead`` (or ``a_lead``), and `Platoon` refuses such a string at
construction, naming both vehicles and the signal.

Three views of the same string, from the vehicles' own definitions:

* `Platoon.nonlinear_system`: a `control.InterconnectedSystem` chaining the
  vehicles' `SaturatedLoop.nonlinear_system`, for
  `control.input_output_response`;
* the describing-function cascade (`Platoon.amplitude_profile` with a method
  of `avsat.frequency_response`): vehicle k sees a sinusoidal leader whose
  amplitude is vehicle k-1's first-harmonic amplitude ``|F_{k-1}| R_{k-1}``,
  and the phases of the ``F_k`` add up along the string;
* simulation of the whole string (``method='simulation'``, module
  `avsat.platoon_sim`), batched over frequencies.

The cascade's assumption
    Vehicle k-1's position is not a sinusoid once a limit is reached. The
    cascade keeps only its first harmonic, the same assumption that the
    single-vehicle DF makes about the loop's own signals (the low-pass
    integrators filter the harmonics). The tests and notebook 06 measure
    what it costs against simulation of the whole platoon.

    Vehicle k's leader in the cascade is the sinusoid ``p_lead = R_k sin``
    with ``v_lead = R_k omega cos`` and ``a_lead = -R_k omega^2 sin``: the
    first-harmonic phasors ``(P, j omega P, -omega^2 P)`` of a P that is
    vehicle k-1's first harmonic of p. They are the first harmonics of
    vehicle k-1's realised ``(v, a)`` only where its ``v`` is ``p'`` and
    its ``a`` is ``p''``. In the seed's loop ``p' = v = sat(v_tilde)`` and
    ``v_tilde' = a``, so ``v_lead`` is exact, but while the speed limit
    clips, ``p'' = 0`` while ``a`` is not: there the cascade's ``a_lead``
    is exact in neither amplitude nor phase, and only the simulation of the
    whole string (which feeds the realised signals) is. A follower without
    feed-forward does not read ``a_lead``, and the question does not arise.

Branches
    Where a vehicle has several stable candidates (a jump resonance), each
    one is a possible steady state and drives the rest of the string
    differently. The cascade follows every stable candidate of every
    vehicle (up to ``max_branches`` per frequency) and reports each branch;
    the values shown are those of the *primary* branch, which takes the
    stable candidate of least amplitude at every vehicle, as
    `avsat.frequency_response` does for one vehicle.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import control as ct
import numpy as np

from .balance import _check_amplitude, _check_omega, candidate_lists
from .loop import SaturatedLoop
from .parallel import map_chunks
from .platoon_response import PlatoonBranch, PlatoonResponse
from .response import METHODS, _explicit_points, _saturated, frequency_response

if TYPE_CHECKING:
    from collections.abc import Iterable
    from concurrent.futures import Executor

    import numpy.typing as npt

    from .platoon_string import StringLoop

__all__ = ["DEFAULT_MAX_BRANCHES", "Platoon"]

#: Default cap on the branches followed per frequency.
DEFAULT_MAX_BRANCHES = 64

_IDF_OPTIONS = ("n_scan", "marginal_tolerance")
#: Methods solved by the vectorised harmonic balance, and their describing rule.
_BALANCE_RULES = {"idf": "df", "didf": "bias_aware"}
#: The seed's vehicle's signals in the platoon's systems (a vehicle has its
#: own, `SaturatedLoop.system_outputs`) and the leader's inputs.
VEHICLE_OUTPUTS = ("p", "v", "a_cmd", "a", "v_tilde")
VEHICLE_INPUTS = ("p_lead", "v_lead")
#: What a follower's leader input is of its predecessor.
LEAD_SOURCES = {"p_lead": "p", "v_lead": "v", "a_lead": "a"}


@dataclass(frozen=True)
class _Solution:
    """One stable steady state of one vehicle for one sinusoidal leader."""

    response: complex
    accel_amplitude: float
    velocity_amplitude: float
    saturated: bool
    candidate: object = None


def _check_vehicles(models):
    try:
        models = tuple(models)
    except TypeError:
        raise ValueError("models must be a sequence of CarFollowingModel or any "
                         "other SaturatedLoop") from None
    if not models:
        raise ValueError("a platoon needs at least one vehicle (models is empty)")
    for index, model in enumerate(models, start=1):
        if not isinstance(model, SaturatedLoop):
            raise ValueError(f"models[{index - 1}] (vehicle {index}) must be a "
                             f"SaturatedLoop (e.g. CarFollowingModel), got "
                             f"{type(model).__name__}")
    for index, (ahead, behind) in enumerate(itertools.pairwise(models), start=1):
        produced = ahead.signals
        for lead in behind.exogenous_inputs:
            if LEAD_SOURCES[lead] not in produced:
                raise ValueError(
                    f"vehicle {index + 1} reads {lead!r}, but vehicle {index} "
                    f"(its leader) has no output {LEAD_SOURCES[lead]!r} to feed it")
    return models


class Platoon:
    """A string of automated vehicles behind one sinusoidally oscillating leader.

    Parameters
    ----------
    models : sequence of SaturatedLoop
        Vehicle 1 (the first follower) first: any `avsat.SaturatedLoop`
        (`CarFollowingModel` included); loops may differ from vehicle to
        vehicle (gains, limits, delays, lags, feed-forward, jerk limits).
        Vehicle k's ``(p_lead, v_lead, a_lead)`` are vehicle k-1's
        ``(p, v, a)``.
    name : str, optional
        Name of the python-control system (default ``'platoon'``).

    Raises
    ------
    ValueError
        For an empty sequence, a vehicle that is not a `SaturatedLoop`, or a
        follower that reads ``v_lead`` (``a_lead``) behind a vehicle whose
        loop has no output ``v`` (``a``); the message names both vehicles
        and the signal.

    Attributes
    ----------
    models : tuple of SaturatedLoop
    n_vehicles : int
    vehicle_names : list of str
        ``'vehicle1'``, ``'vehicle2'``, ...: the subsystem names in
        `nonlinear_system`.

    Examples
    --------
    Three of the seed's default AVs: linearly, vehicle k answers a leader
    of amplitude R with ``|T|^k R``.

    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> platoon = Platoon([default_model()] * 3)
    >>> w = 2 * np.pi * np.array([0.1, 0.3])
    >>> profile = platoon.amplitude_profile(w, 2.0, method='linear')
    >>> profile.amplitude.shape
    (3, 2)
    >>> T = abs(default_model().linear_frequency_response(w))
    >>> bool(np.allclose(profile.amplitude[2], 2.0 * T**3, rtol=1e-12, atol=0))
    True

    Loops mix: an actuator-lagged car ahead of one that feeds its
    predecessor's realised acceleration forward.

    >>> from avsat import CarFollowingModel
    >>> from avsat.scenarios import lagged_model
    >>> mixed = Platoon([lagged_model(0.5),
    ...                  CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
    ...                                    feedforward_gain=0.3)])
    >>> mixed.nonlinear_system().input_labels
    ['p_lead', 'v_lead']
    """

    def __init__(
        self, models: Iterable[SaturatedLoop], *, name: str | None = None
    ) -> None:
        self._models = _check_vehicles(models)
        if name is not None and not isinstance(name, str):
            raise ValueError(f"name must be a string or None, got {name!r}")
        self._name = name or "platoon"

    # (def properties rather than property(lambda ...), so they carry hints)
    @property
    def models(self) -> tuple[SaturatedLoop, ...]:
        """The vehicles, first follower first."""
        return self._models

    @property
    def name(self) -> str:
        """System name."""
        return self._name

    @property
    def n_vehicles(self) -> int:
        """Number of followers in the string."""
        return len(self._models)

    def __len__(self) -> int:
        return len(self._models)

    def __getitem__(
        self, index: int | slice
    ) -> SaturatedLoop | tuple[SaturatedLoop, ...]:
        return self._models[index]

    @property
    def vehicle_names(self) -> list[str]:
        """Subsystem names ``vehicle1``, ``vehicle2``, ..., one per vehicle."""
        return [f"vehicle{k}" for k in range(1, self.n_vehicles + 1)]

    def __repr__(self) -> str:
        return f"Platoon({list(self._models)!r})"

    # -- python-control systems ---------------------------------------------
    @property
    def output_labels(self) -> list[str]:
        """``'p[1]', 'v[1]', 'a_cmd[1]', 'a[1]', 'v_tilde[1]', 'p[2]', ...``.

        Every vehicle's `SaturatedLoop.system_outputs`, suffixed ``[k]``.
        """
        return [f"{signal}[{k}]" for k, model in enumerate(self._models, start=1)
                for signal in model.system_outputs]

    @property
    def state_labels(self) -> list[str]:
        """``'vehicle1_v_tilde', 'vehicle1_p', ...``: each vehicle's own states.

        In each vehicle's ``view.state_labels`` order (the states of the fast
        simulation; `nonlinear_system` adds the Padé states of delays).
        """
        return [f"{name}_{label}" for name, model in zip(self.vehicle_names,
                                                         self._models, strict=True)
                for label in model.view.state_labels]

    @property
    def string_loop(self) -> StringLoop:
        """The whole string as one loop (`avsat.platoon_string.StringLoop`).

        Built at first use and kept; what the simulation integrates.
        """
        cached = self.__dict__.get("_string_loop")
        if cached is None:
            from .platoon_string import StringLoop

            cached = self._string_loop = StringLoop(self._models, name=self._name)
        return cached

    def nonlinear_system(
        self, *, pade_order: int = 4, name: str | None = None
    ) -> ct.InterconnectedSystem:
        """The saturated string as a `control.InterconnectedSystem`.

        Each vehicle is its own `SaturatedLoop.nonlinear_system` (named
        ``vehicle1``, ``vehicle2``, ...), and `control.interconnect` wires
        each leader input that vehicle k+1 reads to vehicle k's signal:
        ``vehicle{k}.p`` to ``vehicle{k+1}.p_lead``, ``vehicle{k}.v`` (the
        saturated speed) to ``vehicle{k+1}.v_lead`` and ``vehicle{k}.a`` (the
        realised acceleration) to ``vehicle{k+1}.a_lead``. Inputs: the leader
        signals that vehicle 1 reads (``p_lead`` [m], ``v_lead`` [m/s],
        ``a_lead`` [m/s^2]); outputs every vehicle's `system_outputs`
        suffixed ``[k]`` (``p[k]``, ``v[k]``, ``a_cmd[k]``, ``a[k]``,
        ``v_tilde[k]`` for the seed's model, see `output_labels`); states
        ``vehicle{k}_<state>`` (and each delay's Padé states).

        Parameters
        ----------
        pade_order : int, optional
            Order of the Padé approximant of each actuation delay.
        name : str, optional
            System name (default: the platoon's).

        Examples
        --------
        >>> import numpy as np
        >>> import control as ct
        >>> from avsat.scenarios import default_model
        >>> sys = Platoon([default_model(accel=True)] * 2).nonlinear_system()
        >>> sys.state_labels
        ['vehicle1_v_tilde', 'vehicle1_p', 'vehicle2_v_tilde', 'vehicle2_p']
        >>> t = np.linspace(0, 20, 201)
        >>> resp = ct.input_output_response(sys, t, [30 * np.sin(t), 30 * np.cos(t)])
        >>> bool(np.max(np.abs(resp.outputs['a[2]'])) <= 5)
        True
        """
        names = self.vehicle_names
        systems = [model.nonlinear_system(pade_order=pade_order, name=label)
                   for model, label in zip(self._models, names, strict=True)]
        connections = []
        pairs = zip(itertools.pairwise(names), self._models[1:], strict=True)
        for (ahead, behind), follower in pairs:
            connections += [[f"{behind}.{lead}", f"{ahead}.{LEAD_SOURCES[lead]}"]
                            for lead in follower.exogenous_inputs]
        outlist = [f"{label}.{signal}" for label, model in zip(names, self._models,
                                                                strict=True)
                   for signal in model.system_outputs]
        first = self._models[0].exogenous_inputs
        return ct.interconnect(
            systems, connections=connections or None,
            inplist=[[f"{names[0]}.{lead}"] for lead in first],
            inputs=list(first), outlist=outlist,
            outputs=self.output_labels, name=name or self._name)

    def _vehicle_index(self, vehicle):
        if vehicle is None:
            return self.n_vehicles
        if (isinstance(vehicle, bool) or not isinstance(vehicle, (int, np.integer))
                or not 1 <= vehicle <= self.n_vehicles):
            raise ValueError(f"vehicle must be an integer in [1, {self.n_vehicles}], "
                             f"got {vehicle!r}")
        return int(vehicle)

    def transfer_function(
        self, vehicle: int | None = None, *, pade_order: int = 4
    ) -> ct.TransferFunction:
        """Linear transfer function ``p_k / p_lead = T_1 T_2 ... T_k``.

        Parameters
        ----------
        vehicle : int, optional
            k, from 1 (the first follower) to `n_vehicles` (the default).
        pade_order : int, optional
            Padé order of the delays (see `SaturatedLoop.transfer_function`).

        Returns
        -------
        control.TransferFunction

        Examples
        --------
        >>> from avsat.scenarios import default_model
        >>> G = Platoon([default_model()] * 2).transfer_function(2)
        >>> G.num[0][0], G.den[0][0]
        (array([4., 4., 1.]), array([ 1.,  6., 11.,  6.,  1.]))
        """
        k = self._vehicle_index(vehicle)
        product = self._models[0].transfer_function(pade_order=pade_order)
        for model in self._models[1:k]:
            product = product * model.transfer_function(pade_order=pade_order)
        return ct.tf(product.num[0][0], product.den[0][0], inputs="p_lead",
                     outputs=f"p[{k}]", name=f"{self._name}_T{k}")

    def linear_frequency_response(
        self, omega: npt.ArrayLike
    ) -> npt.NDArray[np.complex128]:
        """Exact linear ``p_k / p_lead`` of every vehicle, delays included.

        Parameters
        ----------
        omega : float or array_like
            Frequencies [rad/s], ``>= 0``.

        Returns
        -------
        ndarray of complex, shape (n_vehicles,) + omega's shape
            Row k-1 is ``T_1 ... T_k``.
        """
        factors = np.array([m.linear_frequency_response(omega) for m in self._models])
        return np.cumprod(factors, axis=0)

    def simulate(
        self,
        omega: float,
        amplitude: float,
        timepts: npt.ArrayLike | None = None,
        **options: Any,
    ) -> ct.TimeResponseData:
        """Time response of the string from rest (`avsat.platoon_sim.simulate_platoon`).

        Examples
        --------
        >>> from avsat.scenarios import default_model
        >>> resp = Platoon([default_model()] * 2).simulate(1.0, 1.0, periods=1)
        >>> resp.output_labels[:3]
        ['p[1]', 'v[1]', 'a_cmd[1]']
        """
        from .platoon_sim import simulate_platoon

        return simulate_platoon(self, omega, amplitude, timepts, **options)

    # -- frequency responses ------------------------------------------------
    def amplitude_profile(
        self,
        omega: npt.ArrayLike,
        amplitude: npt.ArrayLike,
        *,
        method: str = "idf",
        executor: Executor | None = None,
        chunk_size: int | None = None,
        max_branches: int = DEFAULT_MAX_BRANCHES,
        **options: Any,
    ) -> PlatoonResponse:
        """Oscillation amplitude of every vehicle, by DF cascade or by simulation.

        Parameters
        ----------
        omega : float or array_like
            Leader frequencies [rad/s], 1-D, finite and > 0.
        amplitude : float or array_like
            Leader amplitude R [m], finite and >= 0 (> 0 for simulation): a
            scalar, or one value per frequency (e.g. ``3 / omega**2`` for a
            leader of acceleration amplitude 3 m/s^2).
        method : str
            Any method of `avsat.frequency_response` (``'idf'``, ``'didf'``,
            ``'linear'``, ``'df_approx'``, ...) for the describing-function
            cascade, or
            ``'simulation'`` for the periodic steady state of the whole string
            simulated from rest (`avsat.platoon_sim.simulate_platoon`).
        executor : concurrent.futures.Executor, optional
            Fan the frequencies out in chunks (`avsat.parallel.map_chunks`);
            the result is identical, bit for bit, to the serial run (a
            dask.distributed ``Client(...).get_executor()`` works too).
        chunk_size : int, optional
            Frequencies per chunk.
        max_branches : int, optional
            Cascade: the most branches followed per frequency (see the module
            notes); beyond it the branches of largest candidate indices are
            dropped and ``truncated`` is set.
        **options
            Cascade with ``'idf'`` or ``'didf'``: ``n_scan``,
            ``marginal_tolerance`` (see
            `avsat.oscillation_candidates`); other DF methods: the keywords of
            `avsat.frequency_response`. Simulation: ``rtol``, ``max_periods``,
            ``max_order``, ``early_stop``, ``steps_per_period``, ``max_step``,
            ``max_steps``, ``compiled`` (see
            `avsat.platoon_sim.simulated_profile`).

        Returns
        -------
        PlatoonResponse
            ``amplitude`` shaped (n_vehicles, n_omega): each vehicle's
            first-harmonic oscillation amplitude [m]; ``response`` the complex
            ``p_k / p_lead``; ``vehicle_response`` the complex
            ``F_k = p_k / p_{k-1}``; `PlatoonResponse.plot` and
            `PlatoonResponse.string_stability`.

        Raises
        ------
        ValueError
            For an unknown method (the message lists the valid ones), invalid
            omega or amplitude, or ``'df_approx'`` on a vehicle with both
            saturations finite.
        TypeError
            For an option the method does not take.

        Examples
        --------
        The seed's misjudged truck, ten in a row behind a 1 m leader at
        0.11 Hz: linear theory multiplies the amplitude by 1.4 per truck;
        the limits hold it near 2.65 m.

        >>> import numpy as np
        >>> from avsat.scenarios import misjudged_model
        >>> platoon = Platoon([misjudged_model()] * 10)
        >>> w = np.array([2 * np.pi * 0.11])
        >>> linear = platoon.amplitude_profile(w, 1.0, method='linear')
        >>> idf = platoon.amplitude_profile(w, 1.0, method='idf')
        >>> np.round(linear.amplitude[[0, 4, 9], 0], 2)
        array([ 1.36,  4.72, 22.3 ])
        >>> np.round(idf.amplitude[[0, 4, 9], 0], 2)
        array([1.36, 2.65, 2.65])
        """
        w = np.atleast_1d(_check_omega(omega))
        if w.ndim != 1 or w.size == 0:
            raise ValueError("omega must be a non-empty scalar or 1-D array [rad/s]")
        r = _check_amplitude(amplitude)
        if r.ndim and r.shape != w.shape:
            raise ValueError(f"amplitude must be a scalar or have omega's shape "
                             f"{w.shape}, got shape {r.shape}")
        leader = np.broadcast_to(r, w.shape).astype(float)
        if method == "simulation":
            from .platoon_sim import simulated_profile

            return simulated_profile(self, w, leader, executor=executor,
                                     chunk_size=chunk_size, **options)
        if method not in METHODS:
            valid = ", ".join(map(repr, (*METHODS, "simulation")))
            raise ValueError(f"method must be one of {valid}; got {method!r}")
        self._check_cascade(method, options, max_branches)
        points = map_chunks(_cascade_chunk, [w, leader], executor=executor,
                            chunk_size=chunk_size,
                            args=(self._models, method, options, int(max_branches)))
        return PlatoonResponse.from_branches(self, w, leader, method, points)

    def _check_cascade(self, method, options, max_branches):
        if (isinstance(max_branches, bool)
                or not isinstance(max_branches, (int, np.integer)) or max_branches < 1):
            raise ValueError(
                f"max_branches must be an integer >= 1, got {max_branches!r}")
        if method in _BALANCE_RULES:
            unknown = set(options) - set(_IDF_OPTIONS)
            if unknown:
                raise TypeError(f"amplitude_profile(method={method!r}) got unexpected "
                                f"keyword(s) {sorted(unknown)}")
        if method == "df_approx":
            # frequency_response's own rule: defined for at most one bounded
            # saturation (the seed's loop with both limits finite has two)
            for k, model in enumerate(self._models, start=1):
                if model.view.m > 1:
                    raise ValueError(
                        f"method='df_approx' is undefined for vehicle {k}: it bounds "
                        f"{model.view.m} saturations "
                        f"({', '.join(model.view.saturation_names)}; the seed "
                        "excludes both of its saturations finite); use method='idf'")


# --------------------------------------------------------------------------
# the cascade


def _idf_solutions(model, omega, amplitude, options, describing):
    lists, unbounded = candidate_lists(model, omega, amplitude, describing=describing,
                                       **options)
    out = []
    for cands, no_bound in zip(lists, unbounded.tolist(), strict=True):
        found = [_Solution(c.response, c.accel_amplitude, c.velocity_amplitude,
                           _saturated(c), c) for c in cands if c.stable]
        reason = "unbounded" if no_bound else ("no_stable" if not found else None)
        out.append((found, reason))
    return out


def _explicit_solutions(model, omega, amplitude, method):
    """'linear' and 'df_approx': one solution per point, as `frequency_response`.

    The role amplitudes (NaN where the loop has no such role) and the
    saturation flag (any bounded saturation's linear input amplitude beyond
    its linear range) are those `avsat.frequency_response` reports.
    """
    return [([_Solution(value, accel, velocity, saturated)], None)
            for value, accel, velocity, saturated
            in _explicit_points(omega, amplitude, model, method)]


def _generic_solutions(model, omega, amplitude, method, options):
    """Any other method of `frequency_response`, one call per distinct omega."""
    out = [None] * omega.size
    for w in np.unique(omega):
        rows = np.flatnonzero(omega == w)
        resp = frequency_response(model, np.array([w]), amplitude[rows],
                                  method=method, **options)
        accel = getattr(resp, "accel_amplitude", np.full((rows.size, 1), np.nan))
        velocity = getattr(resp, "velocity_amplitude", np.full((rows.size, 1), np.nan))
        saturated = getattr(resp, "saturated", np.zeros((rows.size, 1), dtype=bool))
        for i, row in enumerate(rows):
            cands = resp.candidates[i][0] if resp.candidates is not None else None
            if cands is not None:
                found = [_Solution(c.response, getattr(c, "accel_amplitude", math.nan),
                                   getattr(c, "velocity_amplitude", math.nan),
                                   bool(saturated[i, 0]), c)
                         for c in cands if getattr(c, "stable", True)]
            elif np.isfinite(resp.complex[i, 0]):
                found = [_Solution(complex(resp.complex[i, 0]), float(accel[i, 0]),
                                   float(velocity[i, 0]), bool(saturated[i, 0]))]
            else:
                found = []
            out[row] = (found, None if found else "no_stable")
    return out


def _vehicle_solutions(model, omega, amplitude, method, options):
    """Per point, ``(stable solutions sorted by amplitude, reason if none)``."""
    if method in _BALANCE_RULES:
        return _idf_solutions(model, omega, amplitude, options, _BALANCE_RULES[method])
    if method in ("linear", "df_approx") and not options:
        return _explicit_solutions(model, omega, amplitude, method)
    return _generic_solutions(model, omega, amplitude, method, options)


class _Lineage:
    """A branch being built: the choices so far and the per-vehicle values."""

    __slots__ = ("choice", "end", "leader", "point", "reason", "solutions")

    def __init__(self, point, leader):
        self.point, self.leader = point, leader
        self.choice, self.solutions = (), ()
        self.end, self.reason = None, None

    def child(self, index, solution):
        new = _Lineage(self.point, abs(solution.response) * self.leader)
        new.choice = (*self.choice, index)
        new.solutions = (*self.solutions, solution)
        return new


def _cascade_chunk(omega, amplitude, models, method, options, max_branches):
    """The DF cascade at the points of one chunk: per point, its branches."""
    omega = np.asarray(omega, dtype=float)
    live = [_Lineage(i, float(r)) for i, r in enumerate(np.asarray(amplitude, float))]
    done = [[] for _ in range(omega.size)]
    truncated = [False] * omega.size
    for vehicle, model in enumerate(models):
        if not live:
            break
        points = np.array([b.point for b in live])
        leaders = np.array([b.leader for b in live])
        found = _vehicle_solutions(model, omega[points], leaders, method, options)
        grown = [[] for _ in range(omega.size)]
        for lineage, (solutions, reason) in zip(live, found, strict=True):
            if not solutions:
                lineage.end, lineage.reason = vehicle + 1, reason
                done[lineage.point].append(lineage)
                continue
            grown[lineage.point] += [lineage.child(j, s)
                                     for j, s in enumerate(solutions)]
        live = []
        for point, children in enumerate(grown):
            if len(children) > max_branches:
                children.sort(key=lambda b: b.choice)
                truncated[point] = True
                children = children[:max_branches]
            live += children
    for lineage in live:
        done[lineage.point].append(lineage)
    n_vehicles = len(models)
    return [(sorted((_branch(b, amplitude[b.point], n_vehicles) for b in branches),
                    key=lambda br: br.choice), truncated[point])
            for point, branches in enumerate(done)]


def _branch(lineage, leader, n_vehicles):
    """A finished `_Lineage` as a `PlatoonBranch` (NaN past its end)."""
    count = len(lineage.solutions)
    pad = n_vehicles - count
    vehicle = np.array([s.response for s in lineage.solutions] + [np.nan] * pad,
                       dtype=complex)
    response = np.cumprod(np.where(np.isfinite(vehicle), vehicle, np.nan))
    return PlatoonBranch(
        choice=lineage.choice, amplitude=np.abs(response) * float(leader),
        response=response, vehicle_response=vehicle,
        accel_amplitude=np.array([s.accel_amplitude for s in lineage.solutions]
                                 + [np.nan] * pad),
        velocity_amplitude=np.array([s.velocity_amplitude for s in lineage.solutions]
                                    + [np.nan] * pad),
        saturated=np.array([s.saturated for s in lineage.solutions] + [False] * pad),
        candidates=tuple(s.candidate for s in lineage.solutions) + (None,) * pad,
        end=lineage.end, reason=lineage.reason)
