"""Harmonic balance of the forced loop: every oscillation candidate, on any loop.

Phasors: ``x(t) = Im(X exp(jwt))``. For the leader ``p_lead = R sin(wt)``
the leader vector is ``W = R (1, jw, -w^2)`` (`LoopView.leader_vector`), and
with ``G = view.frequency_matrices(omega)`` (delays closed exactly) the m
bounded saturations' input phasors Y and output phasors ``U = diag(N(|Y|)) Y``
satisfy::

    Y = G_yw W + G_yu U,      P = G_pw W + G_pu U,      F = P / R,

so the harmonic balance is m real equations ``B_i = |Y_i(N(B))|`` with
``Y(N) = (I - G_yu diag N)^{-1} G_yw W``. Two solvers find every root:

* the **chain path** (`avsat.chainbalance`), when the saturations form one
  driven cycle (`LoopView.chain`): one real equation in the root's input
  amplitude, with a proven root range, a scan containing every regime
  boundary, and a bracketing solver. This is the seed's loop (Section 4.2)
  with or without delay, actuator lag and feed-forward;
* the **general path** (`avsat.multibalance`), on any loop: the fixed points
  ``n = Phi(n) = N(|Y(n)|)`` of the gains on an extended box, found on a
  simplicial triangulation and checked complete by their indices (their sum
  is the Brouwer degree, 1).

Each candidate is then labelled stable or not (`avsat.stability`). The
derivations are in the theory page (``docs/theory.md``, sections "Harmonic
balance" and "Harmonic balance on any loop"). The general fields of a
candidate (amplitudes, phases, gains, regimes, biases, state and delay
phasors) follow the loop's ``view`` order; the legacy fields ``accel_*`` and
``velocity_*`` are those of the signals of the ``'accel'`` and
``'velocity'`` roles (``a_cmd`` and ``v_tilde`` for a `CarFollowingModel`).
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import chainbalance as chainmod
from .dcbalance import coupled_biases, forced_zero_means
from .didf import PLAIN, describing_rule
from .phasors import _Fields, field_outputs, role_table
from .stability import MARGINAL_TOLERANCE, chain_verdicts, determinant_verdicts

if TYPE_CHECKING:
    from .loop import SaturatedLoop

__all__ = ["OscillationCandidate", "oscillation_candidates", "role_table"]

#: Points of the logarithmic scan of the chain variable per grid point
#: (regime boundaries are added to these).
N_SCAN = 96


class FirstHarmonic:
    """``magnitude`` and ``phase`` of a record's complex ``response`` F.

    Shared by the records of every method (`OscillationCandidate`,
    `avsat.PeriodicOrbit`, `avsat.simulate.SimulatedSteadyState`), so that
    ``|F|`` and ``angle F`` mean the same everywhere.
    """

    __slots__ = ()

    @property
    def magnitude(self) -> float:
        """``|F|`` [-]."""
        return abs(self.response)

    @property
    def phase(self) -> float:
        """``angle F`` [rad]."""
        return math.atan2(self.response.imag, self.response.real)


@dataclass(frozen=True)
class OscillationCandidate(FirstHarmonic):
    """One forced-oscillation candidate of the harmonic balance.

    Phases are relative to the leader ``p_lead = R sin(wt)``: in steady state
    the commanded acceleration is ``a_cmd(t) = B_a sin(wt + phi_a)`` and the
    unsaturated speed state is ``v~(t) = B_v sin(wt + phi_v)`` (first
    harmonics).

    Attributes
    ----------
    omega : float
        Frequency [rad/s].
    amplitude : float
        Leader amplitude R [m].
    accel_amplitude : float
        B_a, amplitude of ``a_cmd`` at the acceleration saturation's input
        [m/s^2].
    accel_phase : float
        phi_a [rad], in ``(-pi, pi]``.
    velocity_amplitude : float
        B_v = B_a N_a(B_a) / w, amplitude of ``v~`` at the speed saturation's
        input [m/s].
    velocity_phase : float
        phi_v = phi_a - w d - pi/2 [rad] (the delay d and the integrator
        shift the fundamental), in ``(-pi, pi]``.
    response : complex
        F = p / p_lead = -N exp(-jwd) A / (w^2 R). For ``R = 0`` it is the
        small-signal limit T(jw) while the oscillation itself is zero.
    stable : bool
        The incremental locus does not encircle -1 (`avsat.incremental_locus`).
    marginal : bool
        The locus passes within `locus_distance` < the marginal tolerance of
        -1: the verdict is not to be trusted.
    accel_regime, velocity_regime : str
        ``'linear'``, ``'lower'``, ``'upper'`` or ``'both'``: which limits of
        each saturation the candidate reaches.
    accel_gain, velocity_gain : float
        The describing functions N_a(B_a) and N_v(B_v).
    winding_number : int
        Encirclements of -1 by the locus over one period of theta.
    locus_distance : float
        ``min over theta of |1 + T_o(jw; theta)|``.
    describing : str
        The describing rule of the balance: ``'df'`` (the seed's DF,
        ``method='idf'``) or ``'bias_aware'`` (``method='didf'``; see
        `avsat.didf`). For ``'bias_aware'``, `accel_gain` and
        `velocity_gain` are the bias-aware gains and the regimes are those
        of the biased sinusoids.
    accel_bias : float
        b_a, mean of ``a_cmd`` [m/s^2]: the bias that gives the saturated
        acceleration zero mean where the integrators force that mean to
        zero; on other loops (a jerk limit behind it: mean ``tau_a b_j``)
        the solution of the coupled DC balance (`avsat.dcbalance`). 0.0 for
        ``'df'``.
    velocity_bias : float
        b_v, mean of ``v~`` [m/s]: the bias that gives the saturated speed
        zero mean. 0.0 for ``'df'``.
    position_offset : float
        Mean of the follower's oscillatory position p [m]; for the seed's
        loop ``-b_a / k1`` (from ``mean a_cmd = -k1 mean p + k3 mean v``
        with ``mean v = 0``). 0.0 for ``'df'``.
    saturation_names : tuple of str
        The loop's bounded saturations, in ``loop.view`` order; the general
        fields below follow it.
    input_amplitudes, input_phases : tuple of float
        B_i and the phase of each saturation's input phasor Y_i
        (``y_i(t) = Im(Y_i exp(jwt))``) [unit of the signal], [rad].
    gains : tuple of float
        N_i(B_i) (the rule's gain, `describing`).
    regimes : tuple of str
        Which limits each saturation's (biased) input reaches.
    input_biases : tuple of float
        Mean of each saturation's input (0.0 for ``'df'``).
    state_phasors : tuple of complex
        X, the first harmonic of the state, in ``view.state_labels`` order.
    state_offsets : tuple of float
        The state's mean (0.0 for ``'df'``).
    delay_phasors : tuple of complex
        Phasors of the delay *inputs* r_k (the history before t = 0).

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import misjudged_model
    >>> low, middle, high = oscillation_candidates(misjudged_model(),
    ...                                            2 * np.pi * 0.1, 1.8)
    >>> [c.stable for c in (low, middle, high)]
    [True, False, True]
    >>> round(high.accel_amplitude, 3), high.accel_regime, round(high.magnitude, 3)
    (4.125, 'both', 1.774)
    >>> v0, p0 = high.initial_state      # on the predicted orbit at t = 0
    """

    omega: float
    amplitude: float
    accel_amplitude: float
    accel_phase: float
    velocity_amplitude: float
    velocity_phase: float
    response: complex
    stable: bool
    marginal: bool
    accel_regime: str = "linear"
    velocity_regime: str = "linear"
    accel_gain: float = 1.0
    velocity_gain: float = 1.0
    winding_number: int = 0
    locus_distance: float = field(default=math.inf, compare=False)
    describing: str = "df"
    accel_bias: float = 0.0
    velocity_bias: float = 0.0
    position_offset: float = 0.0
    saturation_names: tuple[str, ...] = field(default=(), compare=False)
    input_amplitudes: tuple[float, ...] = field(default=(), compare=False)
    input_phases: tuple[float, ...] = field(default=(), compare=False)
    gains: tuple[float, ...] = field(default=(), compare=False)
    regimes: tuple[str, ...] = field(default=(), compare=False)
    input_biases: tuple[float, ...] = field(default=(), compare=False)
    state_phasors: tuple[complex, ...] = field(default=(), compare=False)
    state_offsets: tuple[float, ...] = field(default=(), compare=False)
    delay_phasors: tuple[complex, ...] = field(default=(), compare=False)

    @property
    def accel_phasor(self) -> complex:
        """``B_a exp(j phi_a)`` [m/s^2]."""
        return self.accel_amplitude * complex(math.cos(self.accel_phase),
                                              math.sin(self.accel_phase))

    @property
    def velocity_phasor(self) -> complex:
        """``B_v exp(j phi_v)``, the phasor of ``v~`` [m/s]."""
        return self.velocity_amplitude * complex(math.cos(self.velocity_phase),
                                                 math.sin(self.velocity_phase))

    @property
    def position_phasor(self) -> complex:
        """``F R``, the phasor of the follower's oscillatory position p [m]."""
        return self.response * self.amplitude

    @property
    def initial_state(self) -> tuple[float, ...]:
        """The state on the predicted orbit at ``t = 0`` (n-tuple, view state order).

        ``Im(state_phasors) + state_offsets`` (``p_lead(0) = 0``); for the
        seed's loop this is ``(v~(0), p(0))`` [m/s, m]. With a limit reached
        the true orbit is not a sinusoid, so this state is close to it, not
        on it. A record built without `state_phasors` falls back to the
        seed's two states from `velocity_phasor` and `position_phasor`.
        """
        if self.state_phasors:
            return tuple(x.imag + offset for x, offset in
                         zip(self.state_phasors, self.state_offsets, strict=True))
        velocity, position = self.velocity_phasor.imag, self.position_phasor.imag
        if self.velocity_bias or self.position_offset:
            velocity, position = (velocity + self.velocity_bias,
                                  position + self.position_offset)
        return velocity, position

# --------------------------------------------------------------------------
# validation


def _check_omega(omega):
    w = np.asarray(omega, dtype=float)
    if w.ndim > 1:
        raise ValueError(f"omega must be a scalar or 1-D, got shape {w.shape}")
    if w.size == 0:
        raise ValueError("omega must not be empty [rad/s]")
    if not np.all(np.isfinite(w)):
        raise ValueError("omega must be finite [rad/s]")
    if np.any(w <= 0):
        raise ValueError(f"omega must be > 0 [rad/s], got min {w.min()!r}")
    return w


def _check_amplitude(amplitude):
    r = np.asarray(amplitude, dtype=float)
    if r.ndim > 1:
        raise ValueError(f"amplitude must be a scalar or 1-D, got shape {r.shape}")
    if r.size == 0:
        raise ValueError("amplitude must not be empty [m]")
    if not np.all(np.isfinite(r)):
        raise ValueError("amplitude R must be finite [m]")
    if np.any(r < 0):
        raise ValueError(f"amplitude R must be >= 0 [m], got min {r.min()!r}")
    return r


# --------------------------------------------------------------------------
# the chain's coefficients (kept under the seed's names)


def _require_chain(model):
    view = chainmod.chain_view(model)
    if view is None:
        raise ValueError(
            f"the saturations of {model.name!r} do not form one driven cycle "
            "(LoopView.chain is None): the one-amplitude balance does not "
            "apply; use oscillation_candidates or avsat.multibalance")
    return view


def loop_coefficients(model, omega):
    """``(c, f)``: the chain's cycle gain and the root's forcing per unit R.

    ``c = prod g_k`` round the chain and ``f = G_yw[root] W`` (the root's
    input phasor per unit leader amplitude with every saturation output at
    zero), from the loop's view (`avsat.chainbalance`). For the seed's loop
    ``c = exp(-jwd)(k1/w^2 - j k3/w)`` and ``f = exp(-jwd)(k1 + j w k2)``, so
    the balance is ``B_a |1 - N c| = R |f|``.
    """
    chain = chainmod.ChainLoop(_require_chain(model), np.atleast_1d(omega))
    shape = np.shape(omega)
    return chain.c.reshape(shape), chain.forcing.reshape(shape)


def loop_gains(model, omega, accel_amplitude, *, describing="df"):
    """``(N_0, B_1, N_1)`` along the chain for root amplitudes (broadcasting).

    For the seed's loop these are ``(N_a, B_v, N_v)`` with ``B_v = B_a N_a /
    w``. A chain of one saturation gives ``(N_0, nan, 1.0)``.
    """
    rule = describing_rule(describing)
    chain = chainmod.ChainLoop(_require_chain(model), np.atleast_1d(omega))
    scale = [s.reshape(np.shape(omega)) for s in chain.scale.T]
    amplitudes, gains = chainmod.chain_amplitudes(chain.saturations, rule,
                                                  accel_amplitude, scale)
    if len(gains) == 1:
        return gains[0], np.full_like(gains[0], np.nan), np.ones_like(gains[0])
    return gains[0], amplitudes[1], gains[1]


def _root_range(model, omega, forcing, c, rule=PLAIN):
    """Proven bounds ``(lower, upper, delta)`` on every root of the chain's g.

    See `avsat.chainbalance` for the proof; `forcing` is ``R |f|`` and `c`
    the cycle gain (`loop_coefficients`).
    """
    chain = chainmod.ChainLoop(_require_chain(model), np.atleast_1d(omega))
    scale = [s for s in chain.scale.T]
    return chainmod.chain_root_range(chain.saturations, rule,
                                     np.asarray(forcing, dtype=float),
                                     np.asarray(c, dtype=complex), scale)


def solve_balance(model, omega, amplitude, *, n_scan=N_SCAN, describing="df"):
    """All roots of the chain's one-amplitude balance on a flat grid of points.

    The chain path behind `oscillation_candidates` and
    `avsat.frequency_response` (loops whose saturations form one driven
    cycle; the general path is `avsat.multibalance.fixed_points`).

    Parameters
    ----------
    model : SaturatedLoop
    omega, amplitude : ndarray
        Aligned 1-D arrays [rad/s], [m] (already validated).
    n_scan : int
        Scan points per grid point.
    describing : {'df', 'bias_aware'}
        The describing rule (`avsat.didf`).

    Returns
    -------
    roots : ndarray, shape (n_points, max_roots)
        The roots B_r (the root saturation's input amplitude; B_a for the
        seed's loop) of each point in increasing order, NaN-padded. ``R = 0``
        gives the single root 0.
    unbounded : ndarray of bool
        Points without a proven bound on the roots (no candidate returned).
    tangent : ndarray of bool, shape like `roots`
        Roots found as a double root (g touches zero without crossing).

    Raises
    ------
    ValueError
        If the loop is not a chain.
    """
    rule = describing_rule(describing)
    chain = chainmod.ChainLoop(_require_chain(model), np.asarray(omega, dtype=float))
    return chainmod.solve_chain(chain, amplitude, n_scan=n_scan, rule=rule)


def _wrap(phase):
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - phase, 2 * np.pi)


def _check_options(n_scan, marginal_tolerance):
    if isinstance(n_scan, bool) or not isinstance(n_scan, (int, np.integer)) \
            or n_scan < 8:
        raise ValueError(f"n_scan must be an integer >= 8, got {n_scan!r}")
    tol = float(marginal_tolerance)
    if not (math.isfinite(tol) and tol >= 0):
        raise ValueError(f"marginal_tolerance must be finite and >= 0, got "
                         f"{marginal_tolerance!r}")


def _flatten(roots):
    valid = np.isfinite(roots)
    rows, cols = np.nonzero(valid)
    return valid, rows, cols


def _chain_candidates(view, omega, amplitude, n_scan, rule):
    """Chain path: roots, then gains and amplitudes of every saturation."""
    # with the outputs of the candidate fields, so that they reuse its matrices
    chain = chainmod.ChainLoop(view, omega, outputs=field_outputs(view.loop, view))
    roots, unbounded, _ = chainmod.solve_chain(chain, amplitude, n_scan=n_scan,
                                               rule=rule)
    valid, rows, _ = _flatten(roots)
    x = roots[valid]
    scale = [chain.scale[rows, k] for k in range(chain.scale.shape[1])]
    amplitudes, gains = chainmod.chain_amplitudes(chain.saturations, rule, x, scale)
    M = x.size
    gain_array = np.ones((M, view.m))
    amplitude_array = np.zeros((M, view.m))
    for k, i in enumerate(chain.order):
        gain_array[:, i] = gains[k]
        amplitude_array[:, i] = amplitudes[k]
    extra = dict(chain=chain.take(rows), root=x, incomplete=np.zeros(omega.size, bool))
    return roots.shape, valid, rows, gain_array, amplitude_array, unbounded, extra


def _general_candidates(view, omega, amplitude, rule, options):
    from .multibalance import fixed_points

    result = fixed_points(view, omega, amplitude, rule=rule, **options)
    gains = result.gains                                  # (n, width, m)
    valid = np.isfinite(gains[:, :, 0]) if view.m else np.zeros(gains.shape[:2], bool)
    rows, _ = np.nonzero(valid)
    extra = dict(incomplete=result.incomplete, index=result.index[valid])
    return (valid.shape, valid, rows, gains[valid], result.amplitudes[valid],
            result.unbounded, extra)


def _linear_candidates(view, omega, amplitude):
    n = omega.size
    valid = np.ones((n, 1), dtype=bool)
    return ((n, 1), valid, np.arange(n), np.ones((n, 0)), None,
            np.zeros(n, dtype=bool), dict(incomplete=np.zeros(n, bool)))


def analysis_view(model):
    """``(kind, view)``: ``'chain'``, ``'general'`` or ``'linear'``."""
    view = chainmod.chain_view(model)
    if view is not None:
        return "chain", view
    if model.view.m == 0:
        return "linear", model.view
    return "general", model.view


def candidate_grid(model, omega, amplitude, *, n_scan=N_SCAN,
                   marginal_tolerance=MARGINAL_TOLERANCE, describing="df",
                   general_options=None):
    """Candidates of a flat grid, as arrays (the grid path of the solver).

    `describing` (``'df'`` or ``'bias_aware'``) picks the describing rule of
    the balance and of the stability verdicts (`avsat.didf`).
    `general_options` go to `avsat.multibalance.fixed_points` (loops that
    are not a chain).

    Returns
    -------
    fields : dict of ndarray, shape (n, width) (general fields (n, width, m))
        Every field of `OscillationCandidate` plus ``valid`` (the real
        entries), ``describing`` and ``incomplete`` (n,): points whose
        general-path root set failed its index check.
    unbounded : ndarray of bool, shape (n,)
    """
    _check_options(n_scan, marginal_tolerance)
    rule = describing_rule(describing)
    omega = np.asarray(omega, dtype=float)
    amplitude = np.asarray(amplitude, dtype=float)
    kind, view = analysis_view(model)
    if rule is not PLAIN and not forced_zero_means(view):
        # the biases are coupled through the DC balance: every gain depends
        # on every amplitude, which the chain's scan cannot follow
        coupled_biases(model.view)          # refuses a loop it cannot solve
        kind, view = "general", model.view
    if kind == "chain":
        found = _chain_candidates(view, omega, amplitude, int(n_scan), rule)
    elif kind == "general":
        found = _general_candidates(view, omega, amplitude, rule,
                                    dict(general_options or {}))
    else:
        found = _linear_candidates(view, omega, amplitude)
    shape, valid, rows, gains, amplitudes, unbounded, extra = found
    matrices = (extra["chain"].G, extra["chain"].W) if kind == "chain" else None
    fields = _Fields(view, omega[rows], amplitude[rows], gains, amplitudes, rule,
                     matrices)
    if kind == "chain":
        verdicts = chain_verdicts(extra["chain"], fields, rule,
                                  marginal_tolerance=marginal_tolerance)
    else:
        verdicts = determinant_verdicts(view, omega[rows], fields, rule,
                                        marginal_tolerance=marginal_tolerance)
    out = {}

    every = bool(valid.all())                # no padding (e.g. a scalar call)

    def spread(values, fill):
        values = np.asarray(values)
        if every:
            return values.reshape(shape + values.shape[1:]).copy()
        full = np.full(shape + values.shape[1:], fill, dtype=values.dtype
                       if values.dtype != object else object)
        full[valid] = values
        return full

    nan = np.nan
    for role in ("accel", "velocity"):
        amp, phase, gain, regime, bias = fields.role(role)
        out[f"{role}_amplitude"] = spread(amp, nan)
        out[f"{role}_phase"] = spread(_wrap(phase), nan)
        out[f"{role}_gain"] = spread(gain, nan)
        out[f"{role}_regime"] = spread(regime.astype(object), "linear")
        out[f"{role}_bias"] = spread(bias + 0.0, nan)
    out["response"] = spread(fields.response, nan + 0j)
    p_mean = fields.signal_mean("p") if rule is not PLAIN else \
        np.zeros(rows.size)
    out["position_offset"] = spread(p_mean, nan)
    for key, value in verdicts.items():
        out[key] = spread(value, nan if key == "locus_distance" else
                          np.zeros((), dtype=np.asarray(value).dtype)[()])
    # general fields, in loop.view order (bounded saturations only)
    bounded = [i for i, sat in enumerate(view.saturation_objects) if sat.is_bounded]
    general = dict(input_amplitudes=fields.input_amplitudes[:, bounded],
                   input_phases=_wrap(fields.input_phases[:, bounded]),
                   gains=fields.gains[:, bounded],
                   regimes=fields.regimes[:, bounded],
                   input_biases=fields.input_biases[:, bounded] + 0.0,
                   state_phasors=fields.state_phasors,
                   state_offsets=fields.state_offsets,
                   delay_phasors=fields.delay_phasors)
    for key, value in general.items():
        out[key] = spread(value, nan if value.dtype != object else "")
    out["saturation_names"] = tuple(view.saturation_names[i] for i in bounded)
    out["valid"] = valid
    out["describing"] = rule.name
    out["incomplete"] = extra["incomplete"]
    out["analysis"] = kind
    return out, unbounded


# In the order of the dataclass's fields (`candidates_from_fields` builds the
# records positionally; `describing` comes between locus_distance and
# accel_bias, `saturation_names` before the general fields).
_FIELD_NAMES = ("accel_amplitude", "accel_phase", "velocity_amplitude",
                "velocity_phase", "response", "stable", "marginal", "accel_regime",
                "velocity_regime", "accel_gain", "velocity_gain", "winding_number",
                "locus_distance", "accel_bias", "velocity_bias", "position_offset")
_GENERAL_NAMES = ("input_amplitudes", "input_phases", "gains", "regimes",
                  "input_biases", "state_phasors", "state_offsets", "delay_phasors")


def candidates_from_fields(omega, amplitude, fields):
    """Per grid point, the list of its `OscillationCandidate` objects."""
    valid = np.asarray(fields["valid"])
    rows, _ = np.nonzero(valid)
    count = rows.size
    describing = fields.get("describing", "df")
    names = fields.get("saturation_names", ())

    every = bool(valid.all())

    def column(name):
        values = np.asarray(fields[name])
        if every:                     # no padding: boolean indexing is a reshape
            return values.reshape((count, *values.shape[2:])).tolist()
        return values[valid].tolist()

    def constant(value):
        return itertools.repeat(value, count)

    # positional, in the dataclass's field order
    values = zip(
        np.asarray(omega)[rows].tolist(), np.asarray(amplitude)[rows].tolist(),
        *(column(name) for name in _FIELD_NAMES[:13]), constant(describing),
        *(column(name) for name in _FIELD_NAMES[13:]), constant(names),
        *(map(tuple, column(name)) for name in _GENERAL_NAMES), strict=True)
    records = [OscillationCandidate(*value) for value in values]
    out = [[] for _ in range(valid.shape[0])]
    for record, row in zip(records, rows.tolist(), strict=True):
        out[row].append(record)
    return out


def candidate_lists(model, omega, amplitude, *, n_scan=N_SCAN,
                    marginal_tolerance=MARGINAL_TOLERANCE, describing="df",
                    general_options=None):
    """Candidates of a flat grid: ``(list of lists, unbounded flags)``.

    `candidate_grid` also returns the ``incomplete`` flags of the general
    path's completeness check; `avsat.frequency_response` reports them.
    """
    fields, unbounded = candidate_grid(model, omega, amplitude, n_scan=n_scan,
                                       marginal_tolerance=marginal_tolerance,
                                       describing=describing,
                                       general_options=general_options)
    return candidates_from_fields(omega, amplitude, fields), unbounded


def oscillation_candidates(
    model: SaturatedLoop,
    omega: float,
    amplitude: float,
    *,
    marginal_tolerance: float = MARGINAL_TOLERANCE,
    n_scan: int = N_SCAN,
    describing: str = "df",
) -> list[OscillationCandidate]:
    """Every forced-oscillation candidate for the leader ``R sin(wt)``.

    Solves the first-harmonic balance (seed Section 4.2 in phasor form;
    theory page, section "Harmonic balance") for all its roots, and labels
    each root stable or not by the incremental-input describing function
    (seed Section 5 with the corrections of the theory page's section
    "Incremental-input DF"; `avsat.incremental_locus` on a chain loop, the
    determinant of `avsat.stability.incremental_matrix` on any loop). This
    is the one-point case of the grid solver behind
    `avsat.frequency_response`. On a chain loop (the seed's loop, with or
    without delay, lag and feed-forward) the balance is one real equation;
    on any other loop (e.g. a jerk limit) the m gains are found by the
    general solver `avsat.multibalance`, whose completeness is checked by
    the fixed-point indices (a warning names a point that fails it).

    Parameters
    ----------
    model : SaturatedLoop or CarFollowingModel
        The loop. An absent limit has N = 1.
    omega : float
        Frequency [rad/s], finite and > 0.
    amplitude : float
        Leader amplitude R [m], finite and >= 0.
    marginal_tolerance : float, optional
        A candidate is `marginal` when its incremental locus passes within
        this distance of -1 (default `avsat.stability.MARGINAL_TOLERANCE`).
    n_scan : int, optional
        Points of the logarithmic scan of B_a (regime boundaries are added).
    describing : {'df', 'bias_aware'}, optional
        ``'df'`` (default): the seed's describing function. ``'bias_aware'``:
        each saturation's input carries the bias that the DC balance of a
        periodic steady state demands (zero output mean where integrators
        force it; the coupled DC system of `avsat.dcbalance` otherwise, e.g.
        with a jerk limit); the candidates then carry `accel_bias`,
        `velocity_bias`, `position_offset` and `input_biases` (`avsat.didf`,
        ``method='didf'`` of `avsat.frequency_response`). Equal where every
        bias is 0 (symmetric limits on a forced loop).

    Returns
    -------
    list of OscillationCandidate
        On a chain loop sorted by increasing root amplitude (``accel_amplitude``
        for the seed's loop, hence increasing ``|F|``: ``B_a N = w B_v N_v``
        grows with B_a); on other loops by increasing ``|F|``. ``R = 0``
        gives one candidate with zero amplitudes.

    Raises
    ------
    ValueError
        For ``omega <= 0``, non-finite omega or R, ``R < 0``; and when no
        bound on the amplitude exists at this frequency (the loop's
        large-amplitude first harmonic has a pole at j omega).

    Examples
    --------
    The seed's default controller with ``|a| <= 5`` m/s^2 and speeds in
    [0, 20] m/s, for a leader of amplitude 20 m at 0.3 Hz:

    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True, velocity=True)
    >>> (cand,) = oscillation_candidates(model, 2 * np.pi * 0.3, 20.0)
    >>> cand.accel_regime, cand.stable
    ('both', True)
    >>> round(cand.magnitude, 4)
    0.0895
    >>> round(float(abs(model.linear_frequency_response(2 * np.pi * 0.3))), 4)
    0.6286

    Without limits the candidate is the linear response:

    >>> linear = oscillation_candidates(default_model(), 1.0, 3.0)
    >>> linear[0].response, complex(default_model().linear_frequency_response(1.0))
    ((0.6666666666666666-0.3333333333333333j), (0.6666666666666666-0.3333333333333333j))
    """
    w = _check_omega(omega)
    r = _check_amplitude(amplitude)
    if w.ndim or r.ndim:
        raise ValueError("oscillation_candidates takes a scalar omega and amplitude; "
                         "use avsat.frequency_response for grids")
    w, r = w.reshape(1), r.reshape(1)
    fields, unbounded = candidate_grid(
        model, w, r, n_scan=n_scan, marginal_tolerance=marginal_tolerance,
        describing=describing)
    (candidates,) = candidates_from_fields(w, r, fields)
    if fields["incomplete"][0]:
        warnings.warn(
            f"the roots found at omega={float(w[0])!r} rad/s, R={float(r[0])!r} m "
            "do not pass the index check (their fixed-point indices do not sum "
            "to 1): a root may be missing", RuntimeWarning, stacklevel=2)
    if unbounded[0]:
        raise ValueError(
            f"no bounded oscillation at omega={float(w[0])!r} rad/s: the loop's "
            "first harmonic has a pole there for large amplitudes "
            "(the limit-cycle condition 1 = N c with N at its large-amplitude "
            "limit); see avsat.limit_cycles")
    return candidates
