"""Exact stability of a loop's linear mode, with its delays, and its delay margin.

The linear mode (every saturation a unit gain) is ``x' = A0 x + Be e``,
``r = C_r' x``, ``e_k(t) = r_k(t - d_k)`` (`LoopView.mode_system` with the
delays kept open). Its characteristic function is

    chi(s) = det(s I - A(s)),    A(s) = A0 + Be diag(exp(-s d_k)) C_r',

a polynomial without delays (then the roots are the eigenvalues of
``view.linear_matrices()[0]``) and a retarded quasi-polynomial with them.
In a chain of delays (a delay input that depends on another delay's output
without dynamics, ``r = C_r' x + D_re e``) ``diag(exp(-s d_k))`` becomes
``(I - diag(exp(-s d_k)) D_re)^-1 diag(exp(-s d_k))``: a finite sum of
products of delays, since the chain has no cycle (`LoopView.delay_order`),
so chi stays retarded; ``||A(jw)||`` is bounded with
``sum_k ||D_re||^k`` as a factor on the delay term.

Argument principle
------------------
With no root on the imaginary axis, the number of roots in the open right
half-plane is ``Z = n/2 - Delta/pi``, Delta the change of ``arg chi(jw)`` for
w from 0 to infinity (the big semicircle adds ``n pi`` since
``chi(s) / s^n -> 1`` there, ``|exp(-s d)| <= 1``; the lower half of the
axis mirrors the upper). The tail is bounded: on the axis ``|exp(-jwd)| =
1``, so ``||A(jw)|| <= mu = ||A0|| + ||Be|| ||C_r'||`` (spectral norms; times
the chain's factor above) and

    |chi(jw) / (jw)^n - 1| = |det(I - A/(jw)) - 1| <= (1 + mu/w)^n - 1 < 1/2

for ``w > Omega = mu / (1.5^(1/n) - 1)``. Beyond Omega the argument stays
within ``asin(1/2) = pi/6`` of that of ``(jw)^n``, so Delta is the tracked
change on ``[0, Omega]`` plus ``-arg(chi(j Omega) / (j Omega)^n)``. The
tracking grid starts fine enough for the delays (``Omega d / pi`` periods of
``exp(-jwd)``, 8 points each) and is refined wherever one step turns the
argument by more than ``pi/4``. A root on the axis (``|chi|`` at rounding
level somewhere) makes the verdict ``marginal``.

Delay margin
------------
With one delay, ``chi(s) = det(sI - A0) (1 - exp(-sd) G(s))`` with ``G(s) =
C_r' (sI - A0)^{-1} Be``, the transfer round the delay. A root crosses the
axis at ``s = jw`` exactly when ``|G(jw)| = 1`` and ``exp(jwd) = G(jw)``,
i.e. ``d = (angle G(jw) mod 2 pi) / w``: the smallest such d over the
crossing frequencies is the delay margin of a loop stable without delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import brentq

if TYPE_CHECKING:
    from .loop import SaturatedLoop

__all__ = ["LinearStability", "delay_margin", "linear_stability"]

# Largest turn of the argument of chi per grid step, refinement rounds and
# the size of the grid past which the tracking gives up; the relative size
# of |chi| under which a root sits on the axis.
_MAX_STEP = np.pi / 4
_MAX_ROUNDS = 40
_MAX_POINTS = 2_000_000
_AXIS_TOLERANCE = 1e-11


@dataclass(frozen=True)
class LinearStability:
    """Stability of a loop's linear mode (saturations as unit gains).

    Attributes
    ----------
    stable : bool
        Every root in the open left half-plane.
    unstable_roots : int
        Roots in the open right half-plane (with multiplicity).
    marginal : bool
        A root on (or within rounding of) the imaginary axis.
    abscissa : float
        The largest real part of the roots [1/s] (delay-free loops; NaN
        with delays, where the argument principle counts without locating).
    reason : str
        How the verdict was reached, in words.

    Examples
    --------
    >>> from avsat.scenarios import default_model
    >>> linear_stability(default_model(actuation_delay=0.4)).stable
    True
    >>> verdict = linear_stability(default_model(actuation_delay=2.0))
    >>> verdict.stable, verdict.unstable_roots
    (False, 2)
    """

    stable: bool
    unstable_roots: int
    marginal: bool
    abscissa: float
    reason: str

    def __bool__(self) -> bool:
        return self.stable


def _delay_channel(view):
    """``(A0, Be, Cr, Dre)`` of the linear mode with the delays kept open.

    ``Dre`` is None unless a delay input depends on a delay output without
    dynamics (a chain of delays).
    """
    mode = view.mode_system((0,) * view.m, delays_as_identity=False)
    sat = view.saturation_slice
    Cr = view.C_r + view.D_r[:, sat] @ mode["K"]
    Dre = mode["Dre"] if np.any(mode["Dre"]) else None
    return mode["A"], mode["Be"], Cr, Dre


def _chi(A0, Be, Cr, delays, s, Dre=None):
    """chi(s) = det(sI - A0 - Be E(s) Cr) for a 1-D array s.

    ``E(s) = diag(exp(-s d))``; for a chain of delays (``Dre``, the delay
    inputs' static dependence on the delay outputs) ``E(s) = (I - diag(exp(-s
    d)) Dre)^-1 diag(exp(-s d))``, which the chain's order makes a finite sum
    of delay products: the quasi-polynomial stays retarded.
    """
    n = A0.shape[0]
    delay = np.exp(-s[:, None] * delays[None, :])                    # (k, q)
    if Dre is None:
        feedback = np.einsum("iq,kq,qj->kij", Be, delay, Cr)
    else:
        q = delays.size
        closing = np.linalg.solve(np.eye(q) - delay[:, :, None] * Dre,
                                  delay[:, :, None] * Cr[None, :, :])  # (k, q, n)
        feedback = np.einsum("iq,kqj->kij", Be, closing)
    matrix = s[:, None, None] * np.eye(n) - A0 - feedback
    return np.linalg.det(matrix)


def _chain_norm(Dre):
    """A bound on ``||(I - diag(exp(-jwd)) Dre)^-1||`` on the imaginary axis.

    Dre is nilpotent (no cycle of delays), so the inverse is the sum of the
    first q powers, each bounded by ``||Dre||^k``.
    """
    if Dre is None:
        return 1.0
    norm = np.linalg.norm(Dre, 2)
    return float(sum(norm**k for k in range(Dre.shape[0])))


def linear_stability(loop: SaturatedLoop) -> LinearStability:
    """Exact stability of the loop's linear mode, delays included.

    Parameters
    ----------
    loop : SaturatedLoop or CarFollowingModel

    Returns
    -------
    LinearStability

    Examples
    --------
    Without delay, the eigenvalues (here the roots of ``tau_a s^3 + s^2 -
    k3 s + k1``):

    >>> import numpy as np
    >>> from avsat import CarFollowingModel
    >>> lagged = CarFollowingModel(1, 2, 1, actuator_lag=0.5)
    >>> linear_stability(lagged).stable, round(linear_stability(lagged).abscissa, 4)
    (True, -0.3706)
    >>> round(float(np.roots([0.5, 1, 3, 1]).real.max()), 4)
    -0.3706

    With a delay, the argument principle:

    >>> linear_stability(lagged.replace(actuation_delay=0.5)).unstable_roots
    2
    """
    view = loop.view
    n = view.n_states
    if n == 0:
        return LinearStability(True, 0, False, -math.inf, "no states")
    if view.q == 0:
        roots = np.linalg.eigvals(view.linear_matrices()[0])
        abscissa = float(roots.real.max())
        scale = max(1.0, float(np.abs(roots).max()))
        marginal = abs(abscissa) <= _AXIS_TOLERANCE * scale
        unstable = int(np.sum(roots.real > _AXIS_TOLERANCE * scale))
        return LinearStability(unstable == 0 and not marginal, unstable, marginal,
                               abscissa, "eigenvalues of the linear mode")
    A0, Be, Cr, Dre = _delay_channel(view)
    delays = view.delays
    mu = (np.linalg.norm(A0, 2)
          + np.linalg.norm(Be, 2) * np.linalg.norm(Cr, 2) * _chain_norm(Dre))
    top = max(mu, 1e-3) / (1.5 ** (1 / n) - 1)
    count = int(min(_MAX_POINTS, max(512, 8 * top * delays.max() / np.pi)))
    omega = np.linspace(0.0, top, count + 1)
    chi = _chi(A0, Be, Cr, delays, 1j * omega, Dre)
    for _ in range(_MAX_ROUNDS):
        step = np.angle(chi[1:] / chi[:-1])
        coarse = np.flatnonzero(np.abs(step) > _MAX_STEP)
        if coarse.size == 0 or omega.size > _MAX_POINTS:
            break
        middle = 0.5 * (omega[coarse] + omega[coarse + 1])
        omega = np.insert(omega, coarse + 1, middle)
        chi = np.insert(chi, coarse + 1, _chi(A0, Be, Cr, delays, 1j * middle, Dre))
    size = (np.abs(omega) + mu) ** n
    if np.min(np.abs(chi) / size) <= _AXIS_TOLERANCE:
        return LinearStability(False, 0, True, math.nan,
                               "a root on the imaginary axis (argument principle)")
    step = np.angle(chi[1:] / chi[:-1])
    tail = -np.angle(chi[-1] / (1j * top) ** n)
    change = step.sum() + tail
    z = n / 2 - change / np.pi
    unstable = round(z)
    if abs(z - unstable) > 0.25 or np.abs(step).max() > _MAX_STEP:
        raise RuntimeError(f"argument principle did not resolve (Z = {z:.3f})")
    return LinearStability(unstable == 0, unstable, False, math.nan,
                           "argument principle on det(sI - A(s)) with the delays")


def _one_delay_loop(loop):
    blocks = loop.delay_blocks
    if len(blocks) == 1 and blocks[0].seconds > 0:
        return loop
    if not blocks and hasattr(loop, "replace") and hasattr(loop, "actuation_delay"):
        return loop.replace(actuation_delay=1.0)
    if len(blocks) == 1:
        from .loop import DelayBlock, SaturatedLoop

        block = blocks[0]
        swapped = [DelayBlock(1.0, block.input, block.output, name=block.name)
                   if b is block else b for b in loop.loop_blocks]
        return SaturatedLoop(swapped, name=loop.name)
    raise ValueError(
        f"delay_margin needs a loop with exactly one DelayBlock (or a "
        f"CarFollowingModel, whose actuation delay it varies); {loop.name!r} has "
        f"{len(blocks)}")


def delay_margin(model: SaturatedLoop) -> float:
    """Smallest delay [s] at which the linear loop loses stability.

    For a loop with exactly one `DelayBlock` (its length is varied), or a
    `CarFollowingModel` without one (the margin of an actuation delay). The
    crossings of ``|G(jw)| = 1``, G the transfer round the delay in the
    linear mode, give ``d = (angle G(jw) mod 2 pi) / w`` (module docstring);
    the margin is the smallest. ``inf`` when no crossing exists, 0.0 when
    the loop is unstable without the delay. For the seed's loop this is
    ``atan2(-k3 w_c, k1) / w_c`` with ``w_c^2 = (k3^2 + sqrt(k3^4 +
    4 k1^2)) / 2``.

    Examples
    --------
    >>> from avsat.scenarios import default_model
    >>> round(delay_margin(default_model()), 4)
    0.484
    """
    loop = _one_delay_loop(model)
    view = loop.view
    A0, Be, Cr, _ = _delay_channel(view)     # one delay: no chain
    closed = A0 + Be @ Cr
    if np.linalg.eigvals(closed).real.max() >= 0:
        return 0.0
    n = view.n_states

    def transfer(w):
        w = np.atleast_1d(np.asarray(w, dtype=float))
        pencil = 1j * w[:, None, None] * np.eye(n) - A0
        x = np.linalg.solve(pencil, np.broadcast_to(Be, (w.size, *Be.shape)))
        return np.einsum("ij,kjl->kil", Cr, x)[:, 0, 0]

    grid = np.geomspace(1e-4, 1e4, 4001)
    excess = np.log(np.abs(transfer(grid)))
    margin = math.inf
    for i in np.flatnonzero(excess[:-1] * excess[1:] < 0):
        w = brentq(lambda v: math.log(abs(transfer(v)[0])), grid[i], grid[i + 1],
                   xtol=1e-15, rtol=4 * np.finfo(float).eps)
        value = complex(transfer(w)[0])
        angle = math.atan2(value.imag, value.real) % (2 * math.pi)
        margin = min(margin, angle / w)
    return margin
