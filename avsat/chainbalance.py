"""Harmonic balance of a chain loop: one real equation in one amplitude.

When the saturations of a loop form one driven cycle (`LoopView.chain`: the
root r is the only one driven by the leader, every other one's input is its
predecessor's output times one transfer), the first harmonics around the
cycle are fixed by the root's input amplitude ``B_r``. In the chain order
``r = s_0, s_1, ..., s_{L-1}`` with ``g_k = G_yu[s_k, s_{k-1}]`` (k >= 1) and
``g_0 = G_yu[r, s_{L-1}]`` (for L = 1 the root's self-loop)::

    Y_0 = f R + g_0 U_{L-1},   Y_k = g_k U_{k-1},   U_k = N_k(B_k) Y_k,
    B_k = |g_k| N_{k-1}(B_{k-1}) B_{k-1}         (nondecreasing in B_r, since
                                                  B N(B) is nondecreasing)

with ``f = G_yw[r] W`` the root's input per unit leader amplitude while every
saturation output is held at zero. Going once round the cycle,
``Y_0 (1 - N c) = f R`` with ``N = prod N_k`` and ``c = prod g_k``, and
taking moduli leaves the seed's one real equation::

    g(B_r) = B_r |1 - N(B_r) c| - R |f| = 0.

For the seed's loop (acceleration then speed) ``c = exp(-jwd)(k1/w^2 -
j k3/w)``, ``|f| = |k1 + j w k2|`` and ``B_1 = B_a N_a / w``: the balance of
the seed's Section 4.2 (theory page, section "Harmonic balance").

The chain is read on a view that keeps *every* saturation block of the loop
as a source, the unbounded ones too (their N is 1), when that view is a
chain: so for `avsat.CarFollowingModel` the variable is always the seed's
B_a, whichever of its limits are finite. Otherwise the loop's own view
(bounded saturations only) is used, if it is a chain.

All roots, with a proof of the search range
-------------------------------------------
Each N_k is real in ``[N_inf,k, 1]`` (`avsat.didf` rules give ``N_inf`` and
``Y_k``, a bound on ``B (N(B) - N_inf)``). So, with ``N_inf = prod N_inf,k``:

* ``|1 - N c| <= max(|1 - N_inf c|, |1 - c|)`` (convex in N), hence every
  root has ``B_r >= R|f| / max(...)``;
* ``|1 - N c| >= delta``, the distance from 1 to the segment
  ``[N_inf c, c]``, hence every root has ``B_r <= R|f| / delta``;
* by telescoping, ``B_r (N - N_inf) = sum_k B_r N_0..N_{k-1} (N_k - N_inf,k)
  N_inf,k+1..`` and ``B_r N_0..N_{k-1} = B_k / (|g_1|..|g_k|)``, so
  ``B_r (N - N_inf) <= Ysum = sum_k Y_k / (|g_1|..|g_k|) prod_{j>k} N_inf,j``
  and every root has ``B_r <= (R|f| + Ysum |c|) / |1 - N_inf c|``.

``delta = 0`` means ``1 = N c`` for an admissible N (the unforced loop's
first-harmonic limit-cycle condition, `avsat.limit_cycles`); where neither
upper bound holds the point is flagged ``unbounded``.

Inside the range g is evaluated on a logarithmic scan that also holds every
regime boundary of every chain member mapped back to ``B_r`` (nested
monotone root finds), where g has kinks. Sign changes give brackets; strict
local extrema without a sign change (two roots closer than the scan step)
are refined by a bracketing minimiser and split into two brackets when they
cross zero, or kept as one double root when they touch it. All brackets of
a grid go to one call of `scipy.optimize.elementwise.find_root`
(Chandrupatla's method).
"""

from collections.abc import Callable, Sequence
from functools import partial

import numpy as np
from scipy.optimize import elementwise

from .didf import PLAIN

__all__ = ["ChainLoop", "chain_view"]

# Relative widening of the proven root range, so that roots never sit on its
# ends; the relative size under which a local extremum of g counts as a
# double (tangent) root; the relative distance under which two roots are
# one root; the root finder's tolerances.
_RANGE_MARGIN = 1e-6
_TANGENT_TOLERANCE = 1e-12
_DUPLICATE_TOLERANCE = 1e-9
_ROOT_TOLERANCES = dict(xrtol=4 * np.finfo(float).eps, xatol=0.0)
# A regime boundary of a chain member below this fraction of the scan's
# lower end is not located (it cannot fall inside the scan).
_BELOW_RANGE = 1 - 1e-9


def indexed_arguments(
    function: Callable[..., np.ndarray], arrays: Sequence[np.ndarray]
) -> tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], tuple[np.ndarray]]:
    """``(callback, args)`` for scipy's elementwise solvers: one index argument.

    The solvers broadcast, copy and compress every argument, which for a
    small call with many arguments costs more than the iterations. The
    callback gets the index of the elements still running (scipy compresses
    it like any argument) and reads their arguments from `arrays`; the values
    passed to `function` are the same, so is the result.
    """
    n = np.shape(arrays[0])[0]

    def callback(x, index):
        if index.size == n:          # nothing compressed yet: index is arange(n)
            return function(x, *arrays)
        return function(x, *(a[index] for a in arrays))

    return callback, (np.arange(n),)


def _cache(view):
    cache = view.__dict__.get("_balance_cache")
    if cache is None:
        cache = view._balance_cache = {}
    return cache


def full_view(loop):
    """A `LoopView` of `loop` that keeps its unbounded saturations as sources.

    Compiled by the same code as ``loop.view`` from the same blocks; the
    only difference is that an unbounded saturation stays a saturation
    (N = 1) instead of being folded into the LTI part. ``loop.view`` itself
    when every saturation is bounded.
    """
    view = loop.view
    cache = _cache(view)
    if "full_view" not in cache:
        lti, saturations, delays, _, _ = loop._structure()
        if all(block.saturation.is_bounded for block in saturations):
            cache["full_view"] = view
        else:
            from .loop import _Lti, _static_gain
            from .loopview import LoopView, _identity

            lti = list(lti)
            kept = []
            for block in delays:
                if block.seconds > 0:
                    kept.append(block)
                else:
                    lti.append(_identity(_static_gain, _Lti, block))
            full = LoopView.__new__(LoopView)
            full.loop = loop
            full._compile(lti, list(saturations), kept)
            cache["full_view"] = full
    return cache["full_view"]


def chain_view(loop):
    """The view the chain path reads, or None when the loop is not a chain.

    The view with every saturation kept (`full_view`) when it is a chain,
    else ``loop.view`` when it is a chain, else None.
    """
    view = loop.view
    cache = _cache(view)
    if "chain_view" not in cache:
        chosen = None
        full = full_view(loop)
        if full.m and full.chain() is not None:
            chosen = full
        elif view.m and view.chain() is not None:
            chosen = view
        cache["chain_view"] = chosen
    return cache["chain_view"]


class ChainLoop:
    """The chain's transfers at a set of frequencies (vectorised).

    Attributes
    ----------
    view : LoopView
    order : tuple of int
        Saturation indices of `view`, root first.
    saturations : tuple of Saturation
        In chain order.
    omega : ndarray, shape (k,)
    G : FrequencyMatrices
        At omega, with the outputs ``('p', ...)``.
    W : ndarray, shape (k, 3)
        The leader vector ``(1, jw, -w^2)``.
    forcing : ndarray of complex, shape (k,)
        ``f = G_yw[r] W``, the root's input per unit R with every
        saturation output at zero.
    links : ndarray of complex, shape (k, L)
        ``g_0, g_1, ..., g_{L-1}`` (``g_0`` closes the cycle at the root).
    c : ndarray of complex, shape (k,)
        The cycle gain ``prod g_k``.
    scale : ndarray, shape (k, L)
        ``|g_k|`` for k >= 1, and 1 at k = 0: ``B_k = scale_k N_{k-1} B_{k-1}``.
    """

    def __init__(self, view, omega, outputs=("p",)):
        self.view = view
        self.order = view.chain()
        self.saturations = tuple(view.saturation_objects[i] for i in self.order)
        self.omega = np.asarray(omega, dtype=float).ravel()
        self.G = view.frequency_matrices(self.omega, outputs=tuple(outputs))
        self.W = view.leader_vector(self.G.s)
        order = self.order
        root = order[0]
        self.forcing = np.einsum("kj,kj->k", self.G.yw[:, root, :], self.W)
        links = [self.G.yu[:, root, order[-1]]]
        links += [self.G.yu[:, order[k], order[k - 1]] for k in range(1, len(order))]
        self.links = np.stack(links, axis=1)
        c = links[0]
        for link in links[1:]:
            c = c * link
        self.c = c
        scale = np.abs(self.links)
        scale[:, 0] = 1.0
        self.scale = scale

    def take(self, index):
        """The same chain at ``omega[index]`` (no recomputation)."""
        index = np.asarray(index)
        if index.size == self.omega.size and \
                np.array_equal(index, np.arange(index.size)):
            return self                  # every point in order (a scalar call)
        out = ChainLoop.__new__(ChainLoop)
        out.view, out.order, out.saturations = self.view, self.order, self.saturations
        out.omega = self.omega[index]
        out.G = _take_matrices(self.G, index)
        out.W = self.W[index]
        out.forcing, out.links = self.forcing[index], self.links[index]
        out.c, out.scale = self.c[index], self.scale[index]
        return out


def _take_matrices(G, index):
    from .loopview import FrequencyMatrices

    fields = {name: getattr(G, name)[index] for name in
              ("s", "yw", "yu", "zw", "zu", "xw", "xu", "rw", "ru")}
    return FrequencyMatrices(outputs=G.outputs, **fields)


# --------------------------------------------------------------------------
# amplitudes along the chain


def chain_amplitudes(saturations, rule, root_amplitude, scale):
    """Amplitudes B_k and gains N_k along the chain from B_r (broadcasting).

    Parameters
    ----------
    saturations : sequence of Saturation
        In chain order.
    rule : describing rule (`avsat.didf`)
    root_amplitude : ndarray
    scale : sequence of ndarray
        ``scale[k]`` broadcastable against `root_amplitude` (``|g_k|``).

    Returns
    -------
    amplitudes, gains : list of ndarray
    """
    b = np.asarray(root_amplitude, dtype=float)
    amplitudes, gains = [], []
    for k, sat in enumerate(saturations):
        if k:
            b = b * gains[-1] * scale[k]
        amplitudes.append(b)
        gains.append(rule.gain(sat, b))
    return amplitudes, gains


def _product(gains):
    out = gains[0]
    for gain in gains[1:]:
        out = out * gain
    return out


def chain_residual(saturations, rule, x, c_real, c_imag, forcing, *scale):
    """g(B_r) = B_r |1 - N c| - R|f|, elementwise (the solvers' callback)."""
    _, gains = chain_amplitudes(saturations, rule, x, scale)
    gain = _product(gains)
    return x * np.hypot(1 - gain * c_real, gain * c_imag) - forcing


def chain_root_range(saturations, rule, forcing, c, scale):
    """Proven bounds ``(lower, upper, delta)`` on every root; upper may be inf."""
    bounds = [rule.bounds(sat) for sat in saturations]
    n_inf = 1.0
    for far_gain, _ in bounds:
        n_inf = n_inf * far_gain
    # B_r (N - N_inf) <= sum_k Y_k / (|g_1|..|g_k|) prod_{j>k} N_inf,j
    clipped = 0.0
    for k, (_, y_k) in enumerate(bounds):
        if not y_k:
            continue
        term = y_k
        for j in range(1, k + 1):
            term = term / scale[j]
        for far_gain, _ in bounds[k + 1:]:
            term = term * far_gain
        clipped = clipped + term
    far = n_inf * c
    span = c - far
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(np.real((1 - far) * np.conj(span)) / np.abs(span)**2, 0, 1)
    t = np.where(np.abs(span) > 0, t, 0.0)
    delta = np.abs(1 - far - t * span)
    far_gap = np.abs(1 - far)
    with np.errstate(divide="ignore", invalid="ignore"):
        upper = np.minimum(np.where(delta > 0, forcing / delta, np.inf),
                           np.where(far_gap > 0,
                                    (forcing + clipped * np.abs(c)) / far_gap,
                                    np.inf))
        lower = forcing / np.maximum(far_gap, np.abs(1 - c))
    return lower, upper, delta


def _member_breakpoints(saturations, rule, scale, lower, upper):
    """B_r at which each later chain member reaches each regime boundary.

    A boundary already passed below `lower` is NaN without a root find: the
    scan keeps only those inside its range (`_scan_points`).
    """
    points = []
    for k in range(1, len(saturations)):
        sat = saturations[k]
        limits = rule.breakpoints(sat)
        if sat.lower == -sat.upper:
            limits = limits[:1]
        # below x_lin every earlier member is linear (N = 1)
        chain_scale = np.ones_like(upper)
        x_lin = np.full_like(upper, np.inf)
        for j in range(k):
            if j:
                chain_scale = chain_scale * scale[j]
            x_lin = np.minimum(x_lin, saturations[j].linear_amplitude / chain_scale)
        chain_scale = chain_scale * scale[k]
        for limit in limits:
            target = limit / chain_scale
            point = np.where(target <= x_lin, target, np.nan)
            need = (target > x_lin) & np.isfinite(upper)
            if need.any():
                lo, hi = x_lin[need], upper[need]
                sub_scale = [s[need] for s in scale]
                head = saturations[:k + 1]

                def member(b, *sc, head=head, limit=limit):
                    return chain_amplitudes(head, rule, b, sc)[0][-1] - limit

                # B_k is nondecreasing in B_r: past the limit just below
                # `lower`, the boundary lies below the scan (the margin
                # exceeds the root finder's tolerance many times over)
                passed = member(lower[need] * _BELOW_RANGE, *sub_scale) > 0
                ok = (member(hi, *sub_scale) > 0) & ~passed
                sub = np.full(need.sum(), np.nan)
                if ok.any():
                    res = elementwise.find_root(
                        member, (lo[ok], hi[ok]), args=tuple(s[ok] for s in sub_scale),
                        tolerances=_ROOT_TOLERANCES)
                    sub[ok] = res.x
                point[need] = sub
            points.append(point)
    return points


def _scan_points(saturations, rule, scale, lower, upper, n_scan):
    """Logarithmic scan of [lower, upper] plus the regime boundaries, sorted.

    One more point on each side, outside the proven range, makes the two end
    intervals interior: an extremum of g (a nearly tangent root pair) just
    inside an end of the range is then a strict local extremum of the scan.
    Outside the range g keeps its sign, so no root is found there.
    """
    lo = lower * (1 - _RANGE_MARGIN)
    hi = upper * (1 + _RANGE_MARGIN)
    steps = np.arange(-1, n_scan + 1) / (n_scan - 1)
    scan = lo[:, None] * (hi / lo)[:, None] ** steps[None, :]
    breaks = [np.full_like(lo, x) for x in rule.breakpoints(saturations[0])]
    breaks += _member_breakpoints(saturations, rule, scale, lo, upper)
    if breaks:
        extra = np.stack(breaks, axis=1)
        inside = (extra > lo[:, None]) & (extra < hi[:, None])
        # Breakpoints outside the range become copies of the outermost scan
        # point: equal neighbours at the end make neither a sign change nor
        # a strict extremum.
        extra = np.where(inside, extra, scan[:, -1:])
        scan = np.sort(np.concatenate([scan, extra], axis=1), axis=1)
    return scan


def solve_chain(chain, amplitude, *, n_scan, rule=PLAIN):
    """All roots B_r of the chain's balance on a flat grid (see module doc).

    Parameters
    ----------
    chain : ChainLoop
        At the grid's frequencies (one per point).
    amplitude : ndarray
        Leader amplitudes R [m], aligned with ``chain.omega``.

    Returns
    -------
    roots : ndarray, shape (n_points, max_roots)
        Increasing, NaN-padded; ``R = 0`` gives the single root 0.
    unbounded : ndarray of bool
    tangent : ndarray of bool, shape like `roots`
    """
    amplitude = np.asarray(amplitude, dtype=float)
    forcing = amplitude * np.abs(chain.forcing)
    scale = [chain.scale[:, k] for k in range(chain.scale.shape[1])]
    sats = chain.saturations
    lower, upper, _ = chain_root_range(sats, rule, forcing, chain.c, scale)
    unbounded = ~np.isfinite(upper) & (forcing > 0)
    active = np.flatnonzero((forcing > 0) & ~unbounded)
    zero = np.flatnonzero(forcing == 0)
    found = [(zero, np.zeros(zero.size), np.zeros(zero.size, dtype=bool))]
    if active.size:
        problem = _Problem(sats, rule, chain.c[active], forcing[active],
                           [s[active] for s in scale])
        found += [(active[rows], roots, tangent) for rows, roots, tangent in
                  problem.roots(lower[active], upper[active], n_scan)]
    rows = np.concatenate([f[0] for f in found]).astype(int)
    roots = np.concatenate([f[1] for f in found])
    tangent = np.concatenate([f[2] for f in found])
    return collect_roots(amplitude.size, rows, roots, tangent, unbounded)


class _Problem:
    """Scan, bracket and refine the roots of g on the active points."""

    def __init__(self, saturations, rule, c, forcing, scale):
        self.residual = partial(chain_residual, saturations, rule)
        self.saturations, self.rule = saturations, rule
        self.c, self.forcing, self.scale = c, forcing, scale

    def args(self, rows, column=False):
        pick = (lambda a: a[rows][:, None]) if column else (lambda a: a[rows])
        return (pick(self.c.real), pick(self.c.imag), pick(self.forcing),
                *(pick(s) for s in self.scale))

    def refine(self, rows, left, right):
        if rows.size == 0:
            return np.empty(0)
        callback, args = indexed_arguments(self.residual, self.args(rows))
        res = elementwise.find_root(callback, (left, right), args=args,
                                    tolerances=_ROOT_TOLERANCES)
        return res.x

    def roots(self, lower, upper, n_scan):
        rows_all = np.arange(lower.size)
        scan = _scan_points(self.saturations, self.rule, self.scale, lower, upper,
                            n_scan)
        values = self.residual(scan, *self.args(rows_all, column=True))
        found = []
        zr, zc = np.nonzero(values == 0)
        found.append((zr, scan[zr, zc], np.zeros(zr.size, dtype=bool)))
        sr, sc = np.nonzero(values[:, :-1] * values[:, 1:] < 0)
        found.append((sr, self.refine(sr, scan[sr, sc], scan[sr, sc + 1]),
                      np.zeros(sr.size, dtype=bool)))
        # strict local extrema without a sign change: nearly tangent root pairs
        mid, prev, nxt = values[:, 1:-1], values[:, :-2], values[:, 2:]
        is_min = (mid > 0) & (mid < prev) & (mid < nxt)
        is_max = (mid < 0) & (mid > prev) & (mid > nxt)
        er, ec = np.nonzero(is_min | is_max)
        if er.size:
            found += self.split_extrema(er, scan[er, ec], scan[er, ec + 1],
                                        scan[er, ec + 2],
                                        np.where(is_min[er, ec], 1.0, -1.0))
        return found

    def split_extrema(self, rows, left, middle, right, sign):
        """Refine extrema of g; where they cross zero, return the two roots."""
        residual = self.residual

        def objective(b, s, *args):
            return s * residual(b, *args)

        callback, args = indexed_arguments(objective, (sign, *self.args(rows)))
        res = elementwise.find_minimum(callback, (left, middle, right), args=args)
        extreme, value = res.x, res.f_x
        touch = np.abs(value) <= _TANGENT_TOLERANCE * self.forcing[rows]
        cross = (value < 0) & ~touch
        found = [(rows[touch], extreme[touch], np.ones(touch.sum(), dtype=bool))]
        if cross.any():
            r = rows[cross]
            for lo, hi in ((left[cross], extreme[cross]),
                           (extreme[cross], right[cross])):
                found.append((r, self.refine(r, lo, hi), np.zeros(r.size, dtype=bool)))
        return found


def collect_roots(n, rows, roots, tangent, unbounded):
    """Sort roots per point, drop duplicates, pad with NaN."""
    order = np.lexsort((roots, rows))
    rows, roots, tangent = rows[order], roots[order], tangent[order]
    if rows.size:
        same_row = np.r_[False, rows[1:] == rows[:-1]]
        close = np.r_[False, np.abs(np.diff(roots))
                      <= _DUPLICATE_TOLERANCE * np.abs(roots[1:])]
        keep = ~(same_row & close)
        rows, roots, tangent = rows[keep], roots[keep], tangent[keep]
    counts = np.bincount(rows, minlength=n)
    width = max(1, int(counts.max()) if counts.size else 1)
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    column = np.arange(rows.size) - starts[rows]
    out = np.full((n, width), np.nan)
    out_tangent = np.zeros((n, width), dtype=bool)
    out[rows, column] = roots
    out_tangent[rows, column] = tangent
    return out, unbounded, out_tangent
