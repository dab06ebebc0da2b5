"""Self-sustained oscillations of the unforced loop (first harmonic, seed Section 4.1).

Without the leader the first-harmonic balance of a chain loop
(`avsat.chainbalance`) is ``1 = N c(w)`` with c the cycle gain read from the
loop's view and N real in ``[N_inf, 1]``: c must be real and ``>= 1``. For
the seed's loop ``c = exp(-jwd)(k1/w^2 - j k3/w)``; without delay
``Im c = -k3/w > 0`` never vanishes (the seed's Proposition 1).
`limit_cycles` finds the frequencies where ``Im c = 0`` and ``Re c >= 1``,
the amplitudes that close the balance, and their stability by Loeb's
criterion.

On a loop whose saturations do not form a chain (a jerk limit, whose input
depends on its own output) the balance is m-dimensional, ``Y = G_yu(jw)
diag N(|Y|) Y``: `avsat.cyclebalance` solves it (a grid on frequency and
amplitudes, Newton on the 2m real equations, Loeb's criterion along the
family of quasi-linear oscillations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import brentq

from .didf import PLAIN

if TYPE_CHECKING:
    from .loop import SaturatedLoop
    from .nonlinear import Saturation

__all__ = ["LimitCycle", "limit_cycles"]


@dataclass(frozen=True)
class LimitCycle:
    """A self-sustained oscillation of the unforced loop (first harmonic).

    Attributes
    ----------
    omega : float
        Frequency [rad/s].
    accel_amplitude : float
        The chain's root amplitude: B_a, amplitude of ``a_cmd`` [m/s^2], for
        the seed's loop.
    velocity_amplitude : float
        The next chain member's input amplitude, ``B_v = B_a N_a / w`` [m/s]
        for the seed's loop (NaN for a chain of one saturation).
    position_amplitude : float
        Amplitude of the follower's position p, ``B_a N / w^2`` [m] for the
        seed's loop.
    describing_function : float
        N = prod N_k round the chain at the cycle; equals ``1 / c(w)``.
    stable : bool
        Loeb's criterion: a slightly larger amplitude moves the quasi-linear
        root into the left half-plane (``d sigma / dB < 0``).
    growth_rate : float
        ``d sigma / dB`` [1/s per unit of the root amplitude; on a loop that
        is not a chain, of the acceleration saturation's amplitude, else the
        first saturation's, along the family of quasi-linear oscillations
        (`avsat.cyclebalance`)].
    saturation_names : tuple of str
        The bounded saturations (``model.view.saturation_names`` order).
    input_amplitudes, input_phases, gains : tuple of float
        Per saturation: the amplitude B_i of its input's first harmonic,
        its phase [rad] (the root's, or on a general loop the most saturated
        one's, is 0) and ``N_i(B_i)``. On a loop that is not a chain these
        are the cycle (``accel_amplitude`` and ``velocity_amplitude`` are
        the saturations with those roles, NaN if there is none, and
        ``describing_function`` is the product of the gains).

    Examples
    --------
    Found by `limit_cycles`; with 1.2 s of actuation delay the default
    truck oscillates on its own, and the cycle closes the balance
    ``N c(w) = 1``:

    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True, actuation_delay=1.2)
    >>> (cycle,) = limit_cycles(model)
    >>> cycle.stable, round(cycle.omega, 4), round(cycle.accel_amplitude, 3)
    (True, 1.0537, 18.784)
    >>> w, d = cycle.omega, model.actuation_delay
    >>> c = np.exp(-1j * w * d) * (model.k1 / w**2 - 1j * model.k3 / w)
    >>> bool(abs(cycle.describing_function * c - 1) < 1e-9)
    True
    >>> N = model.accel_saturation.describing_function(cycle.accel_amplitude)
    >>> bool(np.isclose(N, cycle.describing_function, rtol=1e-12, atol=0))
    True
    """

    omega: float
    accel_amplitude: float
    velocity_amplitude: float
    position_amplitude: float
    describing_function: float
    stable: bool
    growth_rate: float
    saturation_names: tuple[str, ...] = ()
    input_amplitudes: tuple[float, ...] = ()
    input_phases: tuple[float, ...] = ()
    gains: tuple[float, ...] = ()


def _chain_at(view, omega):
    from .chainbalance import ChainLoop

    return ChainLoop(view, np.atleast_1d(np.asarray(omega, dtype=float)))


def _cycle_gain_derivative(view, s):
    """dc/ds at s, by Cauchy's integral on a circle clear of the open-loop poles.

    The cycle gain is analytic off the eigenvalues of A (and the roots of
    the delay loops' determinant, which the radius also keeps clear of when
    they are not closer than the poles); 32 trapezoid points on a circle of
    a quarter of the distance to the nearest pole give the derivative to
    rounding, ``(1/4)^32`` in theory.
    """
    poles = np.linalg.eigvals(view.A) if view.n_states else np.empty(0)
    distance = np.min(np.abs(s - poles)) if poles.size else abs(s)
    radius = 0.25 * distance
    n = 32
    turn = np.exp(2j * np.pi * np.arange(n) / n)
    points = s + radius * turn
    order = view.chain()
    G = view.frequency_matrices(s=points)
    c = G.yu[:, order[0], order[-1]]
    for k in range(1, len(order)):
        c = c * G.yu[:, order[k], order[k - 1]]
    return np.mean(c / turn) / radius


def limit_cycles(
    model: SaturatedLoop,
    *,
    omega_max: float | None = None,
    method: str = "auto",
) -> list[LimitCycle]:
    """Self-sustained oscillations of the loop without a leader (p_lead = 0).

    First-harmonic balance over frequency and amplitude (seed Section 4.1).
    On a loop whose saturations do not form a chain it is the m-dimensional
    balance ``Y = G_yu(jw) diag N(|Y|) Y`` (``det(I - G_yu diag n) = 0``
    with Y in the null space), solved by `avsat.cyclebalance`, with Loeb's
    criterion generalised to the family of quasi-linear oscillations
    through the cycle; the rest of this paragraph is the chain's fast path.
    On a chain loop (`avsat.chainbalance`): ``1 = N c(w)`` with c the cycle
    gain from the loop's view and N real in ``[N_inf, 1]``. So c must be
    real and ``>= 1``: the frequencies solve ``Im c(w) = 0`` with ``Re c >=
    1``, and then ``N = 1 / c`` gives the amplitude. All frequencies lie
    below ``w_max``, the largest frequency with ``|c(w_max)| = 1`` (for the
    seed's loop ``w_max^2 = (k3^2 + sqrt(k3^4 + 4 k1^2)) / 2``).

    Without delay the seed's ``Im c = -k3 / w > 0``: no limit cycle
    (Proposition 1). An empty list does not prove the loop stable: beyond
    `delay_margin` the linear loop is unstable, and for ``d >= -k3 / k1``
    the seed's quasi-linear characteristic equation has negative damping
    for every N (expand it for small s: ``s^2 + N (k1 - (k3 + k1 d) s) =
    0``), so the first-harmonic balance has no solution and oscillations
    grow without bound; as d approaches ``-k3 / k1`` from below the cycle's
    frequency goes to 0 and its amplitude to infinity.

    The incremental-DF locus of a limit cycle always passes through -1 (at
    ``theta = pi/2`` the perturbation is a time shift of the cycle, which
    neither grows nor decays), so its winding number cannot judge it;
    stability is judged by Loeb's criterion on the quasi-linear
    characteristic equation ``1 - N(B) c(s) = 0``: ``ds/dB = -N' c / (N
    c'(s))`` and the cycle is stable when its real part is negative.

    Parameters
    ----------
    model : SaturatedLoop
        Any loop.
    omega_max : float, optional
        Upper end of the frequency search [rad/s]; default `w_max` (on a
        loop that is not a chain, the largest frequency where the principal
        minors of ``G_yu`` sum to 1, `avsat.cyclebalance`).
    method : {'auto', 'chain', 'general'}
        'auto' takes the chain's solver on a chain loop and the general one
        elsewhere; 'general' solves a chain loop's balance the general way
        too (the tests compare the two); 'chain' refuses other loops.

    Returns
    -------
    list of LimitCycle
        Sorted by frequency. A frequency where ``c = 1`` exactly (the linear
        loop itself is marginally stable there, and any amplitude within the
        linear range balances) is reported with ``accel_amplitude = nan``.

    Raises
    ------
    ValueError
        For a bad `omega_max` or `method`, or ``method='chain'`` on a loop
        that is not a chain.

    Examples
    --------
    >>> from avsat.scenarios import default_model
    >>> limit_cycles(default_model(accel=True))
    []
    >>> (cycle,) = limit_cycles(default_model(accel=True, actuation_delay=1.2))
    >>> round(cycle.omega, 4), cycle.stable
    (1.0537, True)

    The jerk-limited loop is not a chain; with half a second of actuation
    delay it oscillates on its own, both limits reached:

    >>> from avsat import CarFollowingModel
    >>> jerk = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
    ...                          actuator_lag=0.5, jerk_limits=(-2, 2),
    ...                          actuation_delay=0.5)
    >>> (cycle,) = limit_cycles(jerk)
    >>> cycle.saturation_names
    ('accel_saturation', 'jerk_saturation')
    >>> round(cycle.omega, 4), [round(b, 3) for b in cycle.input_amplitudes]
    (1.0327, [4.786, 3.778])
    >>> cycle.stable
    True
    """
    from .chainbalance import chain_view
    from .cyclebalance import checked_omega_max

    if method not in ("auto", "chain", "general"):
        raise ValueError(f"method must be 'auto', 'chain' or 'general', got "
                         f"{method!r}")
    view = chain_view(model) if method != "general" else None
    if view is None and method == "chain":
        raise ValueError(f"the saturations of {model.name!r} do not form a chain; "
                         "use method='auto' or 'general'")
    if view is None:
        return _general_cycles(model, omega_max)
    w_top = checked_omega_max(omega_max)
    if w_top is None:
        w_top = _unit_gain_frequency(view)
        if w_top is None:
            return []
    delay = float(np.sum(view.delays)) if view.q else 0.0
    n = int(max(2000, 64 * w_top * delay / math.pi))
    grid = np.linspace(w_top / n, w_top, n)
    values = _chain_at(view, grid).c.imag

    def imag_c(w):
        return float(_chain_at(view, w).c.imag[0])

    cycles = []
    for i in np.flatnonzero(values[:-1] * values[1:] < 0):
        w = brentq(imag_c, grid[i], grid[i + 1], xtol=1e-15,
                   rtol=4 * np.finfo(float).eps)
        c = complex(_chain_at(view, w).c[0])
        if c.real < 1:
            continue
        cycle = _limit_cycle_at(view, w, 1 / c.real, c)
        if cycle is not None:
            cycles.append(cycle)
    return cycles


def _unit_gain_frequency(view):
    """The largest frequency where ``|c| = 1`` (None if ``|c| < 1`` throughout)."""
    grid = np.geomspace(1e-4, 1e4, 801)
    excess = np.abs(_chain_at(view, grid).c) - 1
    above = np.flatnonzero(excess >= 0)
    if above.size == 0:
        return None
    last = above[-1]
    if last == grid.size - 1:
        raise ValueError("the cycle gain stays >= 1 up to 1e4 rad/s: give "
                         "omega_max")
    return brentq(lambda w: abs(complex(_chain_at(view, w).c[0])) - 1,
                  grid[last], grid[last + 1], xtol=1e-15,
                  rtol=4 * np.finfo(float).eps)


def _limit_cycle_at(view, omega, target, c):
    """The amplitude with N(B_r) = target at `omega`, and its stability."""
    from .chainbalance import chain_amplitudes

    chain = _chain_at(view, omega)
    sats = chain.saturations
    scale = [float(s) for s in chain.scale[0]]

    def gain(b):
        return float(np.prod(chain_amplitudes(sats, PLAIN, b, scale)[1]))

    # N = 1 up to the first limit, then decreases to its large-amplitude limit
    start, factor = math.inf, 1.0
    for k, sat in enumerate(sats):
        if k:
            factor = factor * scale[k]
        start = min(start, sat.linear_amplitude / factor)
    if target >= 1.0:
        return LimitCycle(omega, math.nan, math.nan, math.nan, 1.0, False, math.nan)
    if not math.isfinite(start):
        return None
    hi = 2 * start
    while gain(hi) > target:
        hi *= 2
        if hi > 1e12 * start:
            return None  # target below the large-amplitude limit of N
    b = brentq(lambda x: gain(x) - target, start, hi, xtol=1e-14 * start,
               rtol=4 * np.finfo(float).eps)
    amplitudes, gains = chain_amplitudes(sats, PLAIN, b, scale)
    # dN/dB_r along the chain
    slope, total = 1.0, 0.0
    for k, sat in enumerate(sats):
        if k:
            slope = slope * scale[k] * (gains[k - 1] + amplitudes[k - 1]
                                        * sat_derivative(sats[k - 1],
                                                         amplitudes[k - 1]))
        others = np.prod([g for j, g in enumerate(gains) if j != k])
        total += sat_derivative(sat, amplitudes[k]) * slope * others
    # Loeb on 1 - N(B) c(s) = 0: ds/dB = -N' c / (N c'(s))
    derivative = _cycle_gain_derivative(view, 1j * omega)
    rate = float(np.real(-total * c / (target * derivative)))
    # the position's first harmonic on the cycle (root input of amplitude b)
    p = chain.G.outputs.index("p")
    cumulative, tapped = None, 0.0
    for k, i in enumerate(chain.order):
        link = chain.links[0, k]
        cumulative = gains[0] if k == 0 else cumulative * link * gains[k]
        tapped = tapped + chain.G.zu[0, p, i] * cumulative
    # per bounded saturation (the loop's view; the chain's view may also
    # hold unbounded ones): Y_k = link_k N_{k-1} Y_{k-1}, Y_root = b
    per_name, phase = {}, 0.0
    for k, i in enumerate(chain.order):
        if k:
            phase += float(np.angle(chain.links[0, k]))
        per_name[view.saturation_names[i]] = (
            float(amplitudes[k]), float(np.angle(np.exp(1j * phase))),
            float(gains[k]))
    names = tuple(view.loop.view.saturation_names)
    input_amplitudes, input_phases, view_gains = (
        tuple(per_name[name][j] for name in names) for j in range(3))
    return LimitCycle(omega=float(omega), accel_amplitude=float(b),
                      velocity_amplitude=(float(amplitudes[1]) if len(sats) > 1
                                          else math.nan),
                      position_amplitude=float(abs(tapped) * b),
                      describing_function=float(target), stable=rate < 0,
                      growth_rate=rate,
                      saturation_names=names, input_amplitudes=input_amplitudes,
                      input_phases=input_phases, gains=view_gains)


def _general_cycles(model, omega_max):
    """The m-dimensional balance's roots as LimitCycles (`avsat.cyclebalance`)."""
    from .cyclebalance import unforced_roots

    view = model.view
    roots = unforced_roots(view, omega_max=omega_max)
    if not roots:
        return []
    omega = np.array([r.omega for r in roots])
    G = view.frequency_matrices(omega)
    p = G.outputs.index("p")
    roles = view.roles
    cycles = []
    for k, root in enumerate(roots):
        Y = root.amplitudes * np.exp(1j * root.phases)
        position = abs(complex(G.zu[k, p] @ (root.gains * Y)))
        cycles.append(LimitCycle(
            omega=root.omega,
            accel_amplitude=(float(root.amplitudes[roles["accel"]])
                             if "accel" in roles else math.nan),
            velocity_amplitude=(float(root.amplitudes[roles["velocity"]])
                                if "velocity" in roles else math.nan),
            position_amplitude=float(position),
            describing_function=float(np.prod(root.gains)),
            stable=bool(root.growth_rate < 0), growth_rate=root.growth_rate,
            saturation_names=tuple(view.saturation_names),
            input_amplitudes=tuple(float(b) for b in root.amplitudes),
            input_phases=tuple(float(x) for x in root.phases),
            gains=tuple(float(g) for g in root.gains)))
    return cycles


def sat_derivative(sat: Saturation, amplitude: float) -> float:
    """dN/dB of the seed's describing function (a float)."""
    return float(sat.describing_function_derivative(amplitude))
