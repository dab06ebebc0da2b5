"""The exact periodic orbit's record, `PeriodicOrbit`, and the propagator cache.

`avsat.orbits` finds the orbits; this module turns a converged shot into
its record (first harmonics, means, switching structure and Floquet
multipliers, on any `avsat.SaturatedLoop`), and keeps the
`avsat.piecewise.PiecewiseLinearLoop` of recent (loop, omega) pairs, whose
mode tables are the costly part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .balance import FirstHarmonic
from .orbit_search import _multipliers, _verdict, monodromy
from .piecewise import MODE_NAMES, PiecewiseLinearLoop, block_roles

if TYPE_CHECKING:
    import numpy.typing as npt

    from .loop import SaturatedLoop

__all__ = ["PeriodicOrbit"]

# Samples per horizon for the harmonic distortion.
_THD_SAMPLES = 256


@dataclass(frozen=True)
class PeriodicOrbit(FirstHarmonic):
    """One exact periodic steady state of the forced loop.

    Phases are relative to the leader ``p_lead = R sin(wt)``; phasors follow
    ``x(t) = Im(X e^{jwt})`` (first harmonic). States are in the loop's
    ``view.state_labels`` order (`state_labels`); saturations with a role
    (acceleration, speed, jerk) feed the seed's fields, and every bounded
    saturation the general ones, keyed by `saturation_names`.

    Attributes
    ----------
    omega : float
        Leader frequency [rad/s].
    amplitude : float
        Leader amplitude R [m].
    periods : int
        Period of the orbit in forcing periods (1 for a harmonic orbit).
    initial_state : tuple of float
        The states at ``t = 0`` (where p_lead = 0), in `state_labels` order:
        ``(v_tilde(0) [m/s], p(0) [m])`` for the seed's model.
    response : complex
        First-harmonic ``F = p / p_lead``. For ``R = 0`` (the zero orbit) it is
        the small-signal limit T(jw), as for the DF candidates.
    floquet_multipliers : tuple of complex
        Eigenvalues of the monodromy matrix, by decreasing modulus.
    stable, marginal : bool
        See `avsat.orbits` (section Stability); exclusive.
    switch_times : tuple of float
        Instants [s] in ``(0, periods * 2 pi / w)`` at which a saturation
        changes mode, in order.
    modes : tuple of tuple of str
        The mode in each segment between switches (``len(switch_times) + 1``
        of them): per saturation of `mode_saturations`, ``'lower'``,
        ``'linear'`` or ``'upper'``; ``(accel_mode, velocity_mode)`` for the
        seed's model. The first and the last segment may be the same mode,
        cut at ``t = 0``.
    accel_amplitude, accel_phase : float
        First harmonic of the input of the acceleration saturation
        (``a_cmd``): ``B_a`` [m/s^2] and ``phi_a`` [rad], as in
        `avsat.OscillationCandidate`; NaN for a loop without that role.
    velocity_amplitude, velocity_phase : float
        First harmonic of the input of the speed saturation (``v_tilde``):
        ``B_v`` [m/s] and ``phi_v`` [rad]; NaN without that role.
    mean_position : float
        Mean of p over the orbit [m] (nonzero only with asymmetric limits).
    mean_velocity_state : float
        Mean of the speed saturation's input (v_tilde) over the orbit [m/s],
        its DC bias; NaN without that role. For the seed's model the mean of
        ``a_cmd`` is ``-k1 mean_position``.
    thd : float
        Total harmonic distortion of p: RMS of all harmonics but the first
        and the mean, over the first harmonic, from 256 samples per horizon.
    newton_iterations : int
        Newton iterations from the seed that found it first.
    residual : float
        ``max |P(x0) - x0|`` at the returned state [units of the states].
    residual_history : tuple of float
        That residual before each Newton iteration and after the last.
    seeds : tuple of str
        Seeds from which Newton reached this orbit.
    monodromy : ndarray, shape (n, n)
        ``dP/dx0`` at the orbit.
    model : SaturatedLoop
        The loop (for `trajectory`).
    state_labels : tuple of str
        Names of the states (``view.state_labels``).
    mean_state : tuple of float
        Mean of every state over the orbit.
    state_phasors : tuple of complex
        First harmonic of every state.
    saturation_names : tuple of str
        The bounded saturations, in evaluation order (``view.saturation_names``),
        the order of `input_amplitudes`, `input_phases` and `input_biases`,
        and the keys of `regimes`.
    input_amplitudes, input_phases, input_biases : tuple of float
        First harmonic (amplitude, phase [rad]) and mean of each bounded
        saturation's input, as in the general `avsat.OscillationCandidate`.
    mode_saturations : tuple of str
        The saturation of each entry of a `modes` tuple: every saturation
        block of the loop, those with a role first (acceleration, speed,
        jerk), as `avsat.piecewise.PiecewiseLinearLoop.saturation_names`.
    """

    omega: float
    amplitude: float
    periods: int
    initial_state: tuple[float, ...]
    response: complex
    floquet_multipliers: tuple[complex, ...]
    stable: bool
    marginal: bool
    switch_times: tuple[float, ...]
    modes: tuple[tuple[str, ...], ...]
    accel_amplitude: float
    accel_phase: float
    velocity_amplitude: float
    velocity_phase: float
    mean_position: float
    mean_velocity_state: float
    thd: float
    newton_iterations: int
    residual: float
    residual_history: tuple[float, ...] = field(repr=False)
    seeds: tuple[str, ...] = ()
    monodromy: npt.NDArray[np.float64] | None = field(
        default=None, repr=False, compare=False)
    model: SaturatedLoop | None = field(default=None, repr=False, compare=False)
    state_labels: tuple[str, ...] = field(default=(), repr=False)
    mean_state: tuple[float, ...] = field(default=(), repr=False)
    state_phasors: tuple[complex, ...] = field(default=(), repr=False)
    saturation_names: tuple[str, ...] = field(default=(), repr=False)
    input_amplitudes: tuple[float, ...] = field(default=(), repr=False)
    input_phases: tuple[float, ...] = field(default=(), repr=False)
    input_biases: tuple[float, ...] = field(default=(), repr=False)
    mode_saturations: tuple[str, ...] = field(default=(), repr=False)

    @property
    def max_multiplier(self) -> float:
        """Largest Floquet multiplier modulus ``max |mu|`` [-]."""
        return max(abs(mu) for mu in self.floquet_multipliers)

    def regime_of(self, name: str) -> str:
        """Limits of one saturation reached: ``'linear'``, ``'lower'``,
        ``'upper'`` or ``'both'`` (as `Saturation.regime`)."""
        position = self.mode_saturations.index(name)
        return _regime({mode[position] for mode in self.modes})

    @property
    def regimes(self) -> dict[str, str]:
        """``{name: regime}`` of every bounded saturation (`saturation_names`)."""
        return {name: self.regime_of(name) for name in self.saturation_names}

    def _role_regime(self, role: str) -> str:
        name = _role_names(self.model).get(role)
        return "linear" if name is None else self.regime_of(name)

    @property
    def accel_regime(self) -> str:
        """Limits of the acceleration saturation reached: ``'linear'``, ``'lower'``,
        ``'upper'`` or ``'both'`` (as `Saturation.regime`)."""
        return self._role_regime("accel")

    @property
    def velocity_regime(self) -> str:
        """Limits of the speed saturation reached (as `accel_regime`)."""
        return self._role_regime("velocity")

    @property
    def switch_events(self) -> tuple[tuple[float, str, str, str], ...]:
        """Each switch as ``(t [s], saturation, mode before, mode after)``.

        The switching structure by saturation name; with simultaneous
        switches one event per saturation.

        Examples
        --------
        >>> from avsat import periodic_orbits
        >>> from avsat.scenarios import default_model
        >>> (orbit,) = periodic_orbits(default_model(accel=True), 1.0, 8.0)
        >>> for t, name, before, after in orbit.switch_events:
        ...     print(f"{t:.3f} s: {name} {before} -> {after}")
        1.450 s: accel_saturation linear -> lower
        3.068 s: accel_saturation lower -> linear
        4.591 s: accel_saturation linear -> upper
        6.210 s: accel_saturation upper -> linear
        """
        out = []
        for t, before, after in zip(self.switch_times, self.modes[:-1], self.modes[1:],
                                    strict=True):
            for name, old, new in zip(self.mode_saturations, before, after,
                                      strict=True):
                if old != new:
                    out.append((t, name, old, new))
        return tuple(out)

    def trajectory(
        self, times: npt.ArrayLike | None = None
    ) -> dict[str, npt.NDArray[np.float64]]:
        """Loop signals along the orbit, from the loop's compiled view.

        Parameters
        ----------
        times : array_like, optional
            Instants [s] in ``[0, periods * 2 pi / omega]``; default 257
            uniform instants over the orbit.

        Returns
        -------
        dict of ndarray
            ``'t'`` [s], the leader's ``'p_lead', 'v_lead', 'a_lead'``, every
            state (by its label), every signal of the loop (for the seed's
            model those of `CarFollowingModel.evaluate`: ``'v'`` [m/s],
            ``'a_cmd'``, ``'a'`` [m/s^2], ...) and ``'d_<state>'``, the
            states' derivatives.

        Examples
        --------
        >>> import numpy as np
        >>> from avsat import periodic_orbits
        >>> from avsat.scenarios import default_model
        >>> (orbit,) = periodic_orbits(default_model(accel=True), 1.0, 8.0)
        >>> sig = orbit.trajectory()
        >>> bool(np.abs(sig['a']).max() <= 5.0)
        True
        """
        loop = _loop(self.model, self.omega, self.periods)
        if times is None:
            times = np.linspace(0.0, loop.horizon, 257)
        times = np.asarray(times, dtype=float)
        if np.any(times < 0) or np.any(times > loop.horizon * (1 + 1e-12)):
            raise ValueError(f"times must lie in [0, {loop.horizon!r}] s")
        run = loop.propagate(self.initial_state, self.amplitude,
                             modes=_mode_index(self.modes[0]))
        return _signals(loop, loop.sample(run, times), times)


def _signals(loop, states, times):
    """Every signal of the loop at augmented states (rows), by `view.evaluate`."""
    view, n, w = loop.view, loop.n_states, loop.omega
    s, c = states[:, loop.index_s], states[:, loop.index_c]
    leader = np.stack([s, w * c, -w * w * s])
    x = states[:, :n].T
    names = [name for name in loop.model.signals if name not in view.state_labels]
    evaluated = view.evaluate(x, leader, signals=names)
    out = {"t": times, "p_lead": leader[0], "v_lead": leader[1], "a_lead": leader[2]}
    for i, label in enumerate(view.state_labels):
        out[label] = x[i]
    for name in names:
        out[name] = evaluated[name]
    for i, label in enumerate(view.state_labels):
        out["d_" + label] = evaluated["dx"][i]
    return out


def _regime(modes):
    lower, upper = "lower" in modes, "upper" in modes
    return ("both" if lower and upper else "lower" if lower
            else "upper" if upper else "linear")


def _mode_index(names):
    return tuple(MODE_NAMES.index(name) for name in names)


def _role_names(model):
    """``{role: saturation block name}`` of every saturation block with a role."""
    return block_roles(model)


def _model_key(model):
    """Cache key of a loop: the seed's parameters, or the loop's own matrices.

    Two `CarFollowingModel` objects with equal parameters share one
    `PiecewiseLinearLoop`, without compiling their views; any other loop is
    keyed by what the propagation reads (matrices, rows, limits, names), so
    copies of one loop (e.g. unpickled in a worker process) share one too.
    """
    from .model import CarFollowingModel

    if isinstance(model, CarFollowingModel):
        arguments = model._arguments()
        arguments.pop("name")
        return (type(model), *arguments.items())
    view = model.view
    blocks = model.saturation_blocks
    names = ("p", *(b.input for b in blocks))
    C, D = view.rows(names)
    return (type(model), view.state_labels, view.saturation_names,
            tuple((b.name, b.input, b.saturation.lower, b.saturation.upper)
                  for b in blocks),
            tuple(sorted(_role_names(model).items())), view.q,
            *(array.tobytes() for array in (view.A, view.B, view.C_y, view.D_y,
                                             C, D)))


_LOOPS: dict[tuple[Any, ...], PiecewiseLinearLoop] = {}
_LOOP_CACHE_SIZE = 8


def _loop(model, omega, periods):
    """A cached `PiecewiseLinearLoop` (its mode tables are the costly part)."""
    key = (_model_key(model), float(omega), int(periods))
    loop = _LOOPS.pop(key, None)
    if loop is None:
        loop = PiecewiseLinearLoop(model, omega, periods=periods)
    _LOOPS[key] = loop
    while len(_LOOPS) > _LOOP_CACHE_SIZE:
        _LOOPS.pop(next(iter(_LOOPS)))
    return loop


# --------------------------------------------------------------------------
# the record


def _build_orbit(model, loop, omega, amplitude, shot, seeds, tolerance):
    run = shot.run
    horizon = loop.horizon
    sums = loop.integrals(run)
    if amplitude > 0:
        response = sums.position / amplitude
    else:
        response = complex(model.linear_frequency_response(omega))
    jacobian = monodromy(loop, run).copy()
    multipliers = _multipliers(jacobian)
    stable, marginal = _verdict(multipliers, tolerance)
    (position,) = loop.sample_signals(
        run, np.arange(_THD_SAMPLES) * horizon / _THD_SAMPLES, ("p",))
    spectrum = np.abs(np.fft.rfft(position))
    fundamental = spectrum[loop.periods]
    others = np.delete(spectrum[1:], loop.periods - 1)
    thd = (float(np.sqrt(np.sum(others**2)) / fundamental) if fundamental > 0
           else 0.0)
    modes = tuple(tuple(MODE_NAMES[i] for i in key) for key in run.segment_modes)
    names = loop.saturation_names
    by_name = dict(zip(names, zip(sums.input_phasors, sums.input_means, strict=True),
                       strict=True))
    nan = (complex(math.nan, math.nan), math.nan)
    roles = {role: by_name[name] for role, name in _role_names(model).items()}
    accel, velocity = roles.get("accel", nan), roles.get("velocity", nan)
    bounded = loop.view.saturation_names
    return PeriodicOrbit(
        omega=float(omega), amplitude=float(amplitude), periods=loop.periods,
        initial_state=tuple(float(v) for v in shot.state),
        response=complex(response), floquet_multipliers=multipliers,
        stable=stable, marginal=marginal,
        switch_times=tuple(float(t) for t in run.segment_starts[1:]),
        modes=modes,
        accel_amplitude=abs(accel[0]), accel_phase=_angle(accel[0]),
        velocity_amplitude=abs(velocity[0]), velocity_phase=_angle(velocity[0]),
        mean_position=float(sums.position_mean),
        mean_velocity_state=float(velocity[1]),
        thd=thd, newton_iterations=shot.iterations,
        residual=float(shot.history[-1]), residual_history=tuple(shot.history),
        seeds=tuple(seeds), monodromy=jacobian, model=model,
        state_labels=loop.state_labels, mean_state=tuple(sums.state_means),
        state_phasors=tuple(sums.state_phasors), saturation_names=bounded,
        input_amplitudes=tuple(abs(by_name[name][0]) for name in bounded),
        input_phases=tuple(_angle(by_name[name][0]) for name in bounded),
        input_biases=tuple(float(by_name[name][1]) for name in bounded),
        mode_saturations=names)


def _angle(z):
    if z != z:          # NaN: no such saturation
        return math.nan
    return math.atan2(z.imag, z.real) if z != 0 else 0.0


def _harmonic_size(loop, shot):
    """|first harmonic of p| of a shot's orbit (orders attractors by size)."""
    return abs(loop.integrals(shot.run).position)
