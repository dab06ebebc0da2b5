"""Stability of oscillations: incremental-input DF verdicts and limit cycles.

Forced oscillations (seed Section 5, generalised)
-------------------------------------------------
A perturbation at the forcing frequency on saturation i's input, ``dY_i``,
gives ``dU_i = alpha_i dY_i + beta_i E_i conj(dY_i)`` with ``alpha = N +
B N'/2``, ``beta = B N'/2`` and ``E_i = exp(2j phi_i)`` (phi_i the phase of
Y_i): a real-linear map, the seed's ``N_inc(B, theta) = alpha + beta
exp(-2j theta)`` for ``dY = eps exp(j(phi + theta))``. The perturbation
loop is ``dY = G_yu(jw) dU``: the real-linear operator ``K = G_yu N_inc`` on
``C^m = R^2m`` (`incremental_matrix`). For one saturation the seed's locus
``1 - G N_inc(theta)`` is a circle of centre ``1 - G alpha`` and radius
``|G beta|``; it encircles 0 iff ``det_R(I - K) = |1 - G alpha|^2 - |G
beta|^2 < 0``. Round a chain the real-linear maps compose, and the Schur
complement reduces ``det_R(I - K)`` to that of the composite map, whose
locus is the seed's ``1 - c N_inc,1(theta_1) ... N_inc,L(theta_L)`` with
``theta_{k+1} = theta_k + angle N_inc,k`` (a circle again). So on any loop:

* **stable iff det_R(I - K) > 0** (`determinant_verdicts`); the winding
  number is 1 when the determinant is negative, else 0; the locus distance
  is the smallest singular value of the real ``2m x 2m`` matrix ``I - K``
  (for m = 1 exactly ``min over theta |1 - G N_inc(theta)|``);
* on a chain loop the seed's own test is kept as the fast path
  (`chain_verdicts`): the locus ``T_o(jw; theta)``, theta over one period,
  must not encircle -1. ``T_o`` is the loop opened at the spacing error,
  ``T_o = X / (1 - X)`` with X the response ``P / P_lead`` of the loop whose
  saturations are replaced by their incremental gains; for the seed's loop
  ``T_o = (k1 + k2 s) H / s``, ``H = Ninc / (s - (k3 + k2) Ninc)``,
  ``Ninc = N_a,inc N_v,inc exp(-s d)`` (`open_loop`), with the three
  corrections of the theory page's section "Incremental-input DF" to the
  seed's printed Section 5.3: the inner gain is ``k3 + k2``; the
  denominator holds ``N_a,inc N_v,inc``; and ``theta_v = theta +
  angle N_a,inc`` without the printed ``-pi/2`` (with it all three
  candidates of a jump-resonance set come out stable; with the correction
  the middle one is unstable, confirmed by simulation). The tests show the
  two verdicts equal at every candidate of chain-loop grids.

For the bias-aware balance N and N' are the bias-aware gain and its total
derivative along the zero-mean bias (`avsat.didf`).

A candidate that reaches no limit has ``beta = 0`` and ``alpha = 1``: its
incremental loop is the linear loop, so its verdict is the exact one of the
linear loop instead (`avsat.linear_stability`: unstable beyond the delay
margin). Like the seed's test, this sees only perturbations at the forcing
frequency (a real multiplier +1, saddle type); a period doubling (a
multiplier at -1) is invisible to it.

Unforced oscillations (seed Section 4.1)
----------------------------------------
Without the leader the first-harmonic balance of a chain is ``1 = N c(w)``
with N real in ``[N_inf, 1]``: c must be real and ``>= 1``. For the seed's
loop ``c = exp(-jwd)(k1/w^2 - j k3/w)``; without delay ``Im c = -k3/w > 0``
never vanishes (the seed's Proposition 1). `limit_cycles` finds the
frequencies where ``Im c = 0`` and ``Re c >= 1``, and the amplitudes that
close the balance, with Loeb's criterion for their stability. On other loops
it solves the m-dimensional ``Y = G_yu(jw) diag N(|Y|) Y``
(`avsat.cyclebalance`).

On a loop that is not a chain, `incremental_locus` is the perturbation loop
reduced onto one saturation (a Schur complement of ``I - K``), whose winding
about -1 carries the determinant's verdict (its docstring).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import elementwise

from .chainbalance import _cache, indexed_arguments
from .didf import PLAIN, describing_rule

if TYPE_CHECKING:
    import numpy.typing as npt
    from control import ControlPlot
    from matplotlib.axes import Axes

    from .balance import OscillationCandidate
    from .chainbalance import ChainLoop
    from .didf import _PlainRule
    from .loop import SaturatedLoop
    from .loopview import LoopView
    from .model import CarFollowingModel
from .limitcycles import LimitCycle, limit_cycles
from .lti_stability import delay_margin, linear_stability

__all__ = [
    "MARGINAL_TOLERANCE",
    "LimitCycle",
    "delay_margin",
    "incremental_locus",
    "incremental_matrix",
    "limit_cycles",
    "locus_plot",
    "winding_number",
]

#: A locus that passes within this distance of -1 (or an ``I - K`` whose
#: smallest singular value is below it) marks its candidate ``marginal``:
#: the verdict is not to be trusted. Dimensionless (a loop gain).
MARGINAL_TOLERANCE = 1e-6

# Samples of theta per period at first, the refinement factor and the
# number of refinements of the winding number.
_THETA_SAMPLES = 128
_REFINE_FACTOR = 8
_REFINEMENTS = 3
# The polygon of samples has the winding number of the curve when the point
# is farther from the curve than twice the largest chord-to-arc deviation;
# we ask for this factor.
_SAFETY = 4.0


# --------------------------------------------------------------------------
# the chain's locus, vectorised


class _ChainParts:
    """Per candidate: what the chain's locus needs (arrays, chain order)."""

    def __init__(self, chain, amplitudes, gains, rule):
        order = chain.order
        self.alpha, self.beta = [], []
        for k, i in enumerate(order):
            b = amplitudes[:, i]
            swing = 0.5 * b * rule.gain_derivative(chain.saturations[k], b)
            self.alpha.append(gains[:, i] + swing)
            self.beta.append(swing)
        self.links = [chain.links[:, k] for k in range(len(order))]
        p = chain.G.outputs.index("p")
        self.forcing = chain.forcing
        self.direct = np.einsum("kj,kj->k", chain.G.zw[:, p, :], chain.W)
        self.taps = [chain.G.zu[:, p, i] for i in order]

    def arrays(self):
        return (*self.alpha, *self.beta, *self.links, self.forcing, self.direct,
                *self.taps)

    def sub(self, rows, column=False):
        pick = (lambda a: a[rows, None]) if column else (lambda a: a[rows])
        return tuple(pick(a) for a in self.arrays())


def _chain_z(theta, *arrays):
    """``1 + T_o = 1 / (1 - X)`` on the chain's locus (broadcasting).

    The arrays are NumPy arrays or scalars (`_ChainParts.sub`).

    With ``X = x_w + f t / (1 - N c)`` (t the tapped outputs), this is
    ``(1 - N c) / ((1 - x_w)(1 - N c) - f t)``: one complex division.
    """
    L = (len(arrays) - 2) // 4
    alpha, beta = arrays[:L], arrays[L:2 * L]
    links = arrays[2 * L:3 * L]
    forcing, direct = arrays[3 * L], arrays[3 * L + 1]
    taps = arrays[3 * L + 2:]
    rotation = np.exp(-2j * np.asarray(theta, dtype=float))
    cumulative = tapped = None
    for k in range(L):
        swings = beta[k].any()
        gain = alpha[k] + beta[k] * rotation if swings else alpha[k]
        if swings and k < L - 1 and np.any(beta[k + 1:]):
            # the next saturation sees the perturbation turned by angle N_inc:
            # exp(-2j angle gain) = conj(gain)^2 / |gain|^2 (1 for a real gain)
            turn = np.conj(gain)
            rotation = rotation * (turn * turn) / (gain.real**2 + gain.imag**2)
        cumulative = gain if cumulative is None else cumulative * (links[k] * gain)
        if taps[k].any():
            term = taps[k] * cumulative
            tapped = term if tapped is None else tapped + term
    balance = 1 - cumulative * links[0]
    through = forcing * tapped if tapped is not None else 0.0
    if direct.any():
        out = balance / ((1 - direct) * balance - through)
    else:
        out = balance / (balance - through)
    # a locus of linear gains only is one point: give it the theta shape
    shape = np.broadcast_shapes(np.shape(out), np.shape(rotation))
    return out if np.shape(out) == shape else np.broadcast_to(out, shape)


def _chain_z_abs(theta, *arrays):
    return np.abs(_chain_z(theta, *arrays))


def open_loop(
    model: CarFollowingModel,
    omega: npt.ArrayLike,
    gain: complex | npt.NDArray[np.complex128],
) -> complex | npt.NDArray[np.complex128]:
    """The seed's closed form ``T_o(jw) = (k1 + k2 jw) H / (jw)``, kept as a reference.

    ``H = Ninc / (jw - (k3 + k2) Ninc)``; `gain` is ``Ninc``, the delay
    included. For a `CarFollowingModel` only; every method uses the general
    locus (`incremental_locus`), which the tests show equal to this.
    """
    s = 1j * np.asarray(omega, dtype=float)
    inner = model.k3 + model.k2
    return (model.k1 + model.k2 * s) * gain / (s * (s - inner * gain))


def _candidate_parts(model, candidate):
    from . import chainbalance

    view = chainbalance.chain_view(model)
    if view is None:
        raise ValueError(
            f"the saturations of {model.name!r} do not form a chain, so the "
            "seed's theta-locus is not defined for it; its candidates are judged "
            "by det_R(I - K) (avsat.stability.incremental_matrix)")
    rule = describing_rule(getattr(candidate, "describing", "df"))
    chain = chainbalance.ChainLoop(view, np.array([candidate.omega]))
    root = np.array([_root_amplitude(view, chain, candidate)])
    scale = [s for s in chain.scale.T]
    amplitudes, gains = chainbalance.chain_amplitudes(chain.saturations, rule, root,
                                                      scale)
    a = np.zeros((1, view.m))
    g = np.ones((1, view.m))
    for k, i in enumerate(chain.order):
        a[:, i], g[:, i] = amplitudes[k], gains[k]
    return _ChainParts(chain, a, g, rule)


def _root_amplitude(view, chain, candidate):
    """The chain variable of a candidate: its root saturation's input amplitude."""
    root_name = view.saturation_names[chain.order[0]]
    names = tuple(getattr(candidate, "saturation_names", ()) or ())
    if root_name in names:
        return candidate.input_amplitudes[names.index(root_name)]
    return candidate.accel_amplitude


def incremental_locus(
    model: SaturatedLoop,
    candidate: OscillationCandidate,
    theta: npt.ArrayLike | None = None,
) -> npt.NDArray[np.complex128]:
    """Open-loop incremental frequency response ``T_o(jw; theta)`` of a candidate.

    The locus of seed Section 5.3 with the corrections of the theory page
    (module docstring): ``T_o = X / (1 - X)``, X the loop's response with
    its saturations replaced by their incremental gains, the perturbation at
    the root saturation's input at phase theta. The candidate is stable
    when this closed curve does not encircle -1.

    On a loop whose saturations do not form a chain the perturbation loop
    is reduced onto one saturation r (the acceleration saturation, else the
    first): the Schur complement of ``I - K`` (`incremental_matrix`) onto
    r's real plane, ``S = M_rr - M_ro M_oo^-1 M_or``, is a real-linear map
    ``dY_r -> a dY_r + b conj(dY_r)``, and for ``dY_r = eps exp(j(phi_r +
    theta))`` it multiplies the perturbation by ``z(theta) = a + b exp(2j
    phi_r) exp(-2j theta)``: ``1 - L_r(theta)``, L_r the incremental loop
    gain seen at r with the other saturations' incremental loops closed.
    The locus returned is ``z(theta) - 1 = -L_r(theta)``. z is a circle,
    which encircles 0 (clockwise, winding -1, as the chain's unstable
    loci) iff ``det S = |a|^2 - |b|^2 < 0``, and ``det_R(I - K) = det M_oo
    det S``: when ``det M_oo > 0`` the locus encircles -1 iff the
    determinant verdict (`determinant_verdicts`) says unstable, so the
    verdict reads the same as on a chain (where ``M_oo`` is unipotent and
    ``det M_oo = 1``). For the jerk-limited loop ``M_oo`` is the jerk
    limit's own incremental loop, ``det M_oo = 1 + 4 (alpha^2 - beta^2) /
    (w tau)^2 >= 1`` (``alpha - |beta| = d(N B)/dB >= 0``).

    Parameters
    ----------
    model : SaturatedLoop
    candidate : OscillationCandidate
        Uses its ``omega`` [rad/s], its root amplitude and its
        ``describing`` rule.
    theta : array_like, optional
        Phases of the perturbation relative to the main signal [rad].
        Default: 361 points over one period ``[0, pi]`` (the curve closes).

    Returns
    -------
    ndarray of complex
        ``T_o`` at each theta [-].

    Raises
    ------
    ValueError
        On a loop that is not a chain, if ``det M_oo <= 0`` (the other
        saturations' incremental loop is unstable by itself, and the
        reduced locus cannot carry the verdict; judge by ``det_R(I - K)``).

    Examples
    --------
    >>> import numpy as np
    >>> from avsat import oscillation_candidates
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True)
    >>> (cand,) = oscillation_candidates(model, 2 * np.pi * 0.3, 20.0)
    >>> locus = incremental_locus(model, cand)
    >>> locus.shape, bool(abs(locus[0] - locus[-1]) < 1e-12)
    ((361,), True)
    >>> winding_number(1 + locus)
    0

    The jerk-limited loop is not a chain; its locus is the reduced one:

    >>> from avsat import CarFollowingModel
    >>> jerk = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
    ...                          actuator_lag=0.5, jerk_limits=(-2, 2))
    >>> (cand, *_) = oscillation_candidates(jerk, 1.0, 5.0)
    >>> winding_number(1 + incremental_locus(jerk, cand)), cand.winding_number
    (0, 0)
    """
    from .chainbalance import chain_view

    if theta is None:
        theta = np.linspace(0.0, np.pi, 361)
    theta = np.asarray(theta, dtype=float)
    if chain_view(model) is None:
        return _reduced_locus(model, candidate, theta)
    parts = _candidate_parts(model, candidate)
    return _chain_z(theta, *parts.sub(0)) - 1


def _reduced_locus(model, candidate, theta):
    """``z(theta) - 1`` of the perturbation loop reduced onto one saturation."""
    view = model.view
    names = tuple(candidate.saturation_names)
    order = [names.index(name) for name in view.saturation_names]
    amplitudes = np.asarray(candidate.input_amplitudes, dtype=float)[order]
    phases = np.asarray(candidate.input_phases, dtype=float)[order]
    gains = np.asarray(candidate.gains, dtype=float)[order]
    rule = describing_rule(getattr(candidate, "describing", "df"))
    matrix = incremental_matrix(view, np.array([candidate.omega]), amplitudes[None],
                                phases[None], gains[None], rule)[0]
    m = view.m
    r = view.roles.get("accel", 0)
    mine = [r, m + r]
    others = [i for i in range(2 * m) if i not in mine]
    schur = matrix[np.ix_(mine, mine)]
    if others:
        rest = matrix[np.ix_(others, others)]
        if not np.linalg.det(rest) > 0:
            raise ValueError(
                f"the incremental loop of {model.name!r} without "
                f"{view.saturation_names[r]!r} is unstable by itself (det <= 0): the "
                "reduced locus cannot carry the verdict; judge by det_R(I - K) "
                "(avsat.stability.determinant_verdicts)")
        schur = schur - matrix[np.ix_(mine, others)] @ np.linalg.solve(
            rest, matrix[np.ix_(others, mine)])
    # S (Re, Im) -> (Re, Im) as dY -> a dY + b conj(dY)
    a = 0.5 * complex(schur[0, 0] + schur[1, 1], schur[1, 0] - schur[0, 1])
    b = 0.5 * complex(schur[0, 0] - schur[1, 1], schur[1, 0] + schur[0, 1])
    return a + b * np.exp(2j * phases[r]) * np.exp(-2j * theta) - 1


def winding_number(
    curve: npt.ArrayLike, point: complex = 0.0
) -> int | npt.NDArray[np.int_]:
    """Winding number of a closed sampled curve around `point`.

    The sum of the angles subtended by its chords, ``angle((z[i+1] - p)
    conj(z[i] - p))``, divided by 2 pi. This is exact for the polygon
    through the samples; it is the curve's winding number when the samples
    are fine enough that no chord-to-arc bulge reaches the point (the
    verdicts of `avsat.oscillation_candidates` check and refine this).

    Parameters
    ----------
    curve : array_like of complex
        Samples along the curve (last axis); the last chord closes it back
        to the first.
    point : complex, optional

    Returns
    -------
    int or ndarray of int

    Raises
    ------
    ValueError
        If a sample of `curve` (or `point`) is NaN or infinite: such a
        curve has no winding number (the verdicts never pass one here).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    >>> winding_number(np.exp(1j * t)), winding_number(np.exp(-2j * t) + 3)
    (1, 0)
    >>> winding_number([1, np.nan, 1j])
    Traceback (most recent call last):
        ...
    ValueError: curve has non-finite samples (NaN or inf): no winding number
    """
    z = np.asarray(curve, dtype=complex) - point
    if not np.all(np.isfinite(z)):
        raise ValueError("curve has non-finite samples (NaN or inf): no winding "
                         "number")
    turns = np.angle(np.roll(z, -1, axis=-1) * np.conj(z)).sum(axis=-1) / (2 * np.pi)
    out = np.rint(turns).astype(int)
    return int(out) if out.ndim == 0 else out


def _closest_distance(parts, todo, theta, distance):
    """Refine ``min |1 + T_o|`` around the closest sample (a minimiser call)."""
    k = np.argmin(distance, axis=1)
    step = theta[1] - theta[0]
    middle = theta[k]
    callback, args = indexed_arguments(_chain_z_abs, parts.sub(todo))
    res = elementwise.find_minimum(
        callback, (middle - step, middle, middle + step), args=args)
    sampled = distance[np.arange(distance.shape[0]), k]
    refined = np.where(np.isfinite(res.f_x), res.f_x, sampled)
    return np.minimum(refined, sampled)


def _loop_is_stable(loop):
    cache = _cache(loop.view)
    if "linear_stable" not in cache:
        cache["linear_stable"] = bool(linear_stability(loop).stable)
    return cache["linear_stable"]


def _locus_verdicts(parts, marginal_tolerance):
    m = parts.forcing.size
    winding = np.zeros(m, dtype=int)
    distance = np.full(m, np.inf)
    resolved = np.zeros(m, dtype=bool)
    broken = np.zeros(m, dtype=bool)
    todo = np.arange(m)
    samples = _THETA_SAMPLES
    for _ in range(_REFINEMENTS + 1):
        if todo.size == 0:
            break
        # vertices at even indices, chord midpoints at odd ones
        theta = np.arange(2 * samples) * (np.pi / (2 * samples))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            z = _chain_z(theta[None, :], *parts.sub(todo, column=True))
        finite = np.isfinite(z).all(axis=1)
        if not finite.all():
            broken[todo[~finite]] = True
            todo, z = todo[finite], z[finite]
            if todo.size == 0:
                break
        vertices, mids = z[:, 0::2], z[:, 1::2]
        bulge = np.abs(mids - 0.5 * (vertices + np.roll(vertices, -1, axis=1)))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            dist = _closest_distance(parts, todo, theta, np.abs(z))
        ok = dist > _SAFETY * bulge.max(axis=1)
        winding[todo] = winding_number(vertices)
        distance[todo] = dist
        resolved[todo[ok]] = True
        todo = todo[~ok]
        samples *= _REFINE_FACTOR
    marginal = (distance < marginal_tolerance) | ~resolved
    return winding, distance, marginal, broken


def chain_verdicts(
    chain: ChainLoop,
    fields: Any,
    rule: _PlainRule,
    *,
    marginal_tolerance: float = MARGINAL_TOLERANCE,
) -> dict[str, npt.NDArray[Any]]:
    """Verdicts of chain-loop candidates by the seed's theta-locus.

    Parameters
    ----------
    chain : ChainLoop
        At the candidates' frequencies (one per candidate).
    fields : object with ``input_amplitudes`` and ``gains`` (M, m)
    rule : describing rule

    Returns
    -------
    dict
        ``stable``, ``marginal``, ``winding_number``, ``locus_distance``,
        arrays (M,). A locus with non-finite samples (overflow at extreme
        amplitudes) gets the determinant verdict instead, marked marginal.
    """
    parts = _ChainParts(chain, fields.input_amplitudes, fields.gains, rule)
    winding, distance, marginal, broken = _locus_verdicts(parts, marginal_tolerance)
    stable = winding == 0
    if broken.any():
        rows = np.flatnonzero(broken)
        sub = _SubFields(fields, rows)
        fallback = determinant_verdicts(chain.view, chain.omega[rows], sub, rule,
                                        marginal_tolerance=marginal_tolerance)
        stable[rows] = fallback["stable"]
        winding[rows] = fallback["winding_number"]
        distance[rows] = fallback["locus_distance"]
        marginal[rows] = True
    linear = np.all([b == 0 for b in parts.beta], axis=0)
    if linear.any():
        stable = np.where(linear, _loop_is_stable(chain.view.loop), stable)
    return dict(stable=stable, marginal=marginal, winding_number=winding,
                locus_distance=distance)


class _SubFields:
    def __init__(self, fields, rows):
        self.input_amplitudes = fields.input_amplitudes[rows]
        self.input_phases = fields.input_phases[rows]
        self.gains = fields.gains[rows]


def candidate_verdicts(
    model: SaturatedLoop,
    omega: npt.ArrayLike,
    accel_amplitude: npt.ArrayLike,
    *,
    marginal_tolerance: float = MARGINAL_TOLERANCE,
    describing: str | _PlainRule = "df",
) -> dict[str, npt.NDArray[Any]]:
    """Stability verdicts of chain-loop candidates given their root amplitudes.

    Parameters
    ----------
    model : SaturatedLoop
        A chain loop (`avsat.chainbalance`).
    omega, accel_amplitude : ndarray, shape (M,)
        Frequencies [rad/s] and root amplitudes (B_a for the seed's loop).
    marginal_tolerance : float
        See `MARGINAL_TOLERANCE`.
    describing : {'df', 'bias_aware'}
        The describing rule of the candidates (`avsat.didf`).

    Returns
    -------
    dict
        ``stable``, ``marginal`` (bool), ``winding_number`` (int, over one
        period of theta) and ``locus_distance`` (``min |1 + T_o|``), arrays
        of shape (M,).
    """
    from . import chainbalance

    view = chainbalance.chain_view(model)
    if view is None:
        raise ValueError("candidate_verdicts takes a chain loop; use "
                         "avsat.oscillation_candidates on other loops")
    rule = describing_rule(describing)
    chain = chainbalance.ChainLoop(view, np.asarray(omega, dtype=float))
    x = np.asarray(accel_amplitude, dtype=float)
    amplitudes, gains = chainbalance.chain_amplitudes(
        chain.saturations, rule, x, [s for s in chain.scale.T])
    fields = _SubFields.__new__(_SubFields)
    fields.input_amplitudes = np.zeros((x.size, view.m))
    fields.gains = np.ones((x.size, view.m))
    for k, i in enumerate(chain.order):
        fields.input_amplitudes[:, i] = amplitudes[k]
        fields.gains[:, i] = gains[k]
    fields.input_phases = np.zeros((x.size, view.m))
    return chain_verdicts(chain, fields, rule, marginal_tolerance=marginal_tolerance)


# --------------------------------------------------------------------------
# the general verdict: det_R(I - K)


def incremental_matrix(
    view: LoopView,
    omega: npt.ArrayLike,
    amplitudes: npt.NDArray[np.float64],
    phases: npt.NDArray[np.float64],
    gains: npt.NDArray[np.float64],
    rule: _PlainRule = PLAIN,
    gain_jacobian: npt.NDArray[np.float64] | None = None,
) -> npt.NDArray[np.float64]:
    """The real ``2m x 2m`` matrix ``I - K`` of the perturbation loop.

    ``K = G_yu(jw) N_inc`` acting on ``(Re dY, Im dY)``, where each
    saturation maps ``dY_i -> alpha_i dY_i + beta_i exp(2j phi_i) conj(dY_i)``
    (module docstring). With `gain_jacobian` ``J = dN/dB`` (coupled biases,
    `avsat.dcbalance`) the amplitude of each input moves every gain: with
    ``dB_j = Re(exp(-j phi_j) dY_j)``, ``dU_i = N_i dY_i + B_i exp(j phi_i)
    sum_j J_ij dB_j``, which for a diagonal J is the map above
    (``beta_i = B_i J_ii / 2``).

    Parameters
    ----------
    view : LoopView
    omega : ndarray, shape (M,)
    amplitudes, phases, gains : ndarray, shape (M, m)
        B_i, phi_i [rad] and N_i of the candidates.
    rule : describing rule
    gain_jacobian : ndarray, shape (M, m, m), optional
        ``dN_i/dB_j``; replaces the rule's diagonal ``dN_i/dB_i``.

    Returns
    -------
    ndarray, shape (M, 2m, 2m)
    """
    omega = np.asarray(omega, dtype=float)
    m = view.m
    unique, inverse = np.unique(omega, return_inverse=True)
    G = view.frequency_matrices(unique).yu[inverse]                  # (M, m, m)
    M = omega.size
    real = np.block([[G.real, -G.imag], [G.imag, G.real]]) if M else \
        np.zeros((0, 2 * m, 2 * m))
    if gain_jacobian is not None:
        cos, sin = np.cos(phases), np.sin(phases)
        local = np.zeros((M, 2 * m, 2 * m))
        diag = np.arange(m)
        local[:, diag, diag] = gains
        local[:, m + diag, m + diag] = gains
        # (Re dU, Im dU) += B (cos, sin) J (cos, sin) . (Re dY, Im dY)
        spread = np.concatenate([amplitudes * cos, amplitudes * sin], axis=1)
        project = np.concatenate([cos, sin], axis=1)
        jac2 = np.tile(gain_jacobian, (1, 2, 2))
        local += spread[:, :, None] * jac2 * project[:, None, :]
        return np.eye(2 * m) - real @ local
    swing = np.zeros_like(amplitudes)
    for i, sat in enumerate(view.saturation_objects):
        b = amplitudes[:, i]
        swing[:, i] = 0.5 * b * rule.gain_derivative(sat, b)
    alpha, beta = gains + swing, swing
    cos2, sin2 = np.cos(2 * phases), np.sin(2 * phases)
    local = np.zeros((M, 2 * m, 2 * m))
    diag = np.arange(m)
    local[:, diag, diag] = alpha + beta * cos2
    local[:, diag, m + diag] = beta * sin2
    local[:, m + diag, diag] = beta * sin2
    local[:, m + diag, m + diag] = alpha - beta * cos2
    return np.eye(2 * m) - real @ local


def determinant_verdicts(
    view: LoopView,
    omega: npt.ArrayLike,
    fields: Any,
    rule: _PlainRule,
    *,
    marginal_tolerance: float = MARGINAL_TOLERANCE,
) -> dict[str, npt.NDArray[Any]]:
    """Verdicts of any loop's candidates: stable iff ``det_R(I - K) > 0``.

    Returns
    -------
    dict
        ``stable``, ``marginal``, ``winding_number`` (1 when the determinant
        is negative, else 0) and ``locus_distance`` (the smallest singular
        value of ``I - K``), arrays (M,). A candidate in the linear regime
        of every saturation gets the linear loop's exact verdict.
    """
    omega = np.asarray(omega, dtype=float)
    M = omega.size
    if view.m == 0 or M == 0:
        stable = np.full(M, _loop_is_stable(view.loop) if M else True)
        return dict(stable=stable, marginal=np.zeros(M, dtype=bool),
                    winding_number=np.zeros(M, dtype=int),
                    locus_distance=np.full(M, np.inf))
    coupling = getattr(fields, "gain_jacobian", None)
    matrix = incremental_matrix(view, omega, fields.input_amplitudes,
                                fields.input_phases, fields.gains, rule,
                                gain_jacobian=coupling)
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.isfinite(matrix).all(axis=(1, 2))
        safe = np.where(finite[:, None, None], matrix, np.eye(matrix.shape[1]))
        det = np.linalg.det(safe)
        sigma = np.linalg.svd(safe, compute_uv=False)[:, -1]
    stable = det > 0
    marginal = (sigma < marginal_tolerance) | ~finite
    if coupling is not None:
        linear = np.all(coupling == 0, axis=(1, 2))
    else:
        swing = np.zeros(fields.input_amplitudes.shape)
        for i, sat in enumerate(view.saturation_objects):
            b = fields.input_amplitudes[:, i]
            swing[:, i] = rule.gain_derivative(sat, b)
        linear = np.all(swing == 0, axis=1)
    if linear.any():
        stable = np.where(linear, _loop_is_stable(view.loop), stable)
    return dict(stable=stable, marginal=marginal,
                winding_number=np.where(det < 0, 1, 0),
                locus_distance=np.where(finite, sigma, np.nan))


# --------------------------------------------------------------------------
# plot


def locus_plot(
    model: SaturatedLoop,
    candidate: OscillationCandidate,
    *,
    ax: Axes | None = None,
    theta: npt.ArrayLike | None = None,
    title: str | None = None,
) -> ControlPlot:
    """Plot the incremental locus of a candidate with the point -1 marked.

    Parameters
    ----------
    model : SaturatedLoop
        Any loop (on one that is not a chain, the reduced locus of
        `incremental_locus`).
    candidate : OscillationCandidate
    ax : matplotlib Axes, optional
    theta : array_like, optional
        Passed to `incremental_locus`.
    title : str, optional
        Default: the candidate's B_a and verdict.

    Returns
    -------
    control.ControlPlot
        ``lines`` shaped (1, 1) (the locus and the marker of -1).

    Examples
    --------
    >>> import numpy as np
    >>> from avsat import oscillation_candidates
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True)
    >>> (cand,) = oscillation_candidates(model, 2 * np.pi * 0.3, 20.0)
    >>> locus_plot(model, cand).axes.shape
    (1, 1)
    """
    import matplotlib.pyplot as plt
    from control import ControlPlot

    locus = incremental_locus(model, candidate, theta)
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.0, 4.6))
    fig = ax.figure
    verdict = "stable" if candidate.stable else "unstable"
    if candidate.marginal:
        verdict += ", marginal"
    lines = np.empty((1, 1), dtype=object)
    lines[0, 0] = ax.plot(locus.real, locus.imag, color="tab:blue",
                          label=f"T_o(jw; theta), B_a={candidate.accel_amplitude:.3g}")
    lines[0, 0] += ax.plot([-1.0], [0.0], marker="+", markersize=12, color="tab:red",
                           linestyle="none", label="-1")
    ax.axhline(0, color="0.7", linewidth=0.6, zorder=0)
    ax.axvline(0, color="0.7", linewidth=0.6, zorder=0)
    ax.set_xlabel("Re T_o")
    ax.set_ylabel("Im T_o")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    legend = ax.legend(fontsize="small")
    ax.set_title(title or f"{candidate.omega / (2 * np.pi):.3g} Hz, "
                 f"R={candidate.amplitude:.3g} m: {verdict}")
    return ControlPlot(lines, np.array([[ax]]), fig, legend=legend)
