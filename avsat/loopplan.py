"""The right-hand side of a saturated loop, compiled for small batches.

`LoopPlan` is built once per `avsat.loopview.LoopView` (`plan_for`) and
evaluates the view's equations elementwise::

    y_i = C_y[i] x + D_y[i] s,   u_i = sat_i(y_i)     in evaluation order
    x'  = A x + B s,             r_k = C_r[k] x + D_r[k] s
    s   = (p_lead, v_lead, a_lead, u, e)

`LoopView.evaluate` is the dense reference (one `numpy.tensordot` per matrix
and a concatenation of the sources); on the batches of the fast simulators
(one to a few hundred cases) its per-call overhead is most of its cost. The
plan keeps, per row, the list of nonzero coefficients and walks it with one
multiply-add per entry (a coefficient of +-1 costs a single add), so a row
costs as many operations as it has entries, and each case is computed by
itself: a case's values never depend on the other cases of its batch.

The plan also reads the loop's structure (`LoopPlan.relative_degree`): how
smooth a delay input stays where a saturation switches or where a kink
arrives at a delay output, which the fast simulator's delay lines need.
"""

import math
import weakref

import numpy as np

__all__ = ["LoopPlan", "Stage", "plan_for"]

N_LEADER = 3
#: Relative degrees at or above this are not tracked (`LoopPlan.relative_degree`).
UNTRACKED = 3

_PLANS = weakref.WeakKeyDictionary()


def plan_for(view):
    """The `LoopPlan` of a view, built at first use and kept with it."""
    plan = _PLANS.get(view)
    if plan is None:
        plan = _PLANS[view] = LoopPlan(view)
    return plan


def _terms(n, c, d):
    """Nonzero coefficients of a row on the value slots (states, then sources).

    A unit coefficient comes first where there is one, so that the sum
    starts from a value rather than from its negative or multiple.
    """
    terms = ([(int(j), float(c[j])) for j in np.flatnonzero(c)]
             + [(n + int(j), float(d[j])) for j in np.flatnonzero(d)])
    return tuple(sorted(terms, key=lambda term: term[1] != 1.0))


def _combine(values, terms, shape):
    """``sum(coefficient * values[slot])`` over `terms`, left to right."""
    if not terms:
        return np.zeros(shape)
    (slot, gain), *rest = terms
    total = values[slot] if gain == 1.0 else (
        -values[slot] if gain == -1.0 else gain * values[slot])
    for slot, gain in rest:
        if gain == 1.0:
            total = total + values[slot]
        elif gain == -1.0:
            total = total - values[slot]
        else:
            total = total + gain * values[slot]
    return total


def _sum_source(terms, constants):
    """Python source of `_combine` for `terms`, the same operations in order.

    Coefficients other than +-1 become names bound in `constants`, so that
    the compiled sum multiplies by the very same floats.
    """
    if not terms:
        return "zeros(shape)"

    def scaled(slot, gain):
        name = f"c{len(constants)}"
        constants[name] = gain
        return f"{name} * v{slot}"

    (slot, gain), *rest = terms
    text = (f"v{slot}" if gain == 1.0 else
            f"(-v{slot})" if gain == -1.0 else scaled(slot, gain))
    for slot, gain in rest:
        if gain == 1.0:
            text = f"({text} + v{slot})"
        elif gain == -1.0:
            text = f"({text} - v{slot})"
        else:
            text = f"({text} + {scaled(slot, gain)})"
    return text


def _clip_source(saturation, value, constants):
    """Python source of ``saturation(value)`` for arrays, as `Saturation` clips.

    ``minimum(maximum(y, lower), upper)``, without the operation of an
    infinite limit (which leaves y unchanged, NaN included).
    """
    lower, upper = float(saturation.lower), float(saturation.upper)
    index = len(constants)
    constants[f"lo{index}"], constants[f"hi{index}"] = lower, upper
    if math.isinf(lower):
        return f"minimum({value}, hi{index})"
    if math.isinf(upper):
        return f"maximum({value}, lo{index})"
    return f"minimum(maximum({value}, lo{index}), hi{index})"


def _compiled_core(plan):
    """``core(x, leader, delayed) -> (y, u, dx)``, `LoopPlan.evaluate`'s arithmetic.

    The right-hand side is called several times per Runge-Kutta step for
    small batches, where walking the coefficient lists costs more than the
    arithmetic; the generated function does the same operations in the
    same order (so the same floats), without the walk.
    """
    n, m, q = plan.n_states, plan.m, plan.q
    constants = {"zeros": np.zeros, "empty": np.empty, "minimum": np.minimum,
                 "maximum": np.maximum}
    lines = ["def core(x, leader, delayed):", "    shape = x.shape[1:]"]
    lines += [f"    v{i} = x[{i}]" for i in range(n)]
    lines += [f"    v{n + k} = leader[{k}]" for k in range(N_LEADER)]
    lines += [f"    v{n + N_LEADER + m + k} = delayed[{k}]" for k in range(q)]
    for i, terms in enumerate(plan.y_terms):
        lines.append(f"    y{i} = {_sum_source(terms, constants)}")
        clipped = _clip_source(plan.saturations[i], f"y{i}", constants)
        lines.append(f"    v{n + N_LEADER + i} = {clipped}")
    lines.append("    dx = empty(x.shape)")
    for a, terms in enumerate(plan.dx_terms):
        lines.append(f"    dx[{a}] = {_sum_source(terms, constants)}")
    ys = ", ".join(f"y{i}" for i in range(m))
    us = ", ".join(f"v{n + N_LEADER + i}" for i in range(m))
    lines.append(f"    return [{ys}], [{us}], dx")
    namespace = dict(constants)
    # the source holds names and operators only; every float is bound by name
    exec("\n".join(lines), namespace)
    return namespace["core"]


class Stage:
    """The loop's signals at one Runge-Kutta stage (or grid point), for a batch.

    Attributes
    ----------
    x, dx : ndarray, shape (n_states, ...)
        States and their derivatives.
    y, u : list of ndarray
        Inputs and outputs of the bounded saturations (evaluation order).
    e : list of ndarray
        Delay outputs.
    leader : tuple
        ``(p_lead, v_lead, a_lead)`` (``a_lead`` None where the loop does
        not use it).

    ``stage[name]`` gives any named signal of the loop, a state label, a
    leader signal or ``'d_' + state label``; `r` the delay inputs.
    """

    __slots__ = ("_cache", "_r", "_values", "dx", "e", "leader", "plan", "u", "x", "y")

    def __init__(self, plan, x, dx, y, u, leader, e, values):
        self.plan, self.x, self.dx, self.y, self.u = plan, x, dx, y, u
        self.leader, self.e, self._values = leader, e, values
        self._r = None
        self._cache = {}

    @property
    def r(self):
        """Delay inputs (list of q arrays)."""
        if self._r is None:
            shape = self.x.shape[1:]
            self._r = [_combine(self._values, terms, shape)
                       for terms in self.plan.r_terms]
        return self._r

    def __getitem__(self, name):
        value = self._cache.get(name)
        if value is None:
            value = self._cache[name] = self.plan.signal(self, name)
        return value

    def __contains__(self, name):
        return self.plan.knows(name)

    def select(self, keep):
        """The stage of the cases in `keep` only (index array)."""
        leader = tuple(None if v is None else v[keep] for v in self.leader)
        values = None
        out = Stage(self.plan, self.x[:, keep], self.dx[:, keep],
                    [v[keep] for v in self.y], [v[keep] for v in self.u], leader,
                    [v[keep] for v in self.e], values)
        out._values = self.plan.values(out.x, leader, out.u, out.e)
        if self._r is not None:
            out._r = [v[keep] for v in self._r]
        return out

    def joined(self, other):
        """The stage of these cases followed by those of `other` (same plan)."""
        def both(a, b):
            return [np.concatenate([u, v], axis=-1) for u, v in zip(a, b, strict=True)]

        leader = tuple(None if u is None else np.concatenate([u, v])
                       for u, v in zip(self.leader, other.leader, strict=True))
        x = np.concatenate([self.x, other.x], axis=1)
        out = Stage(self.plan, x, np.concatenate([self.dx, other.dx], axis=1),
                    both(self.y, other.y), both(self.u, other.u), leader,
                    both(self.e, other.e), None)
        out._values = self.plan.values(out.x, leader, out.u, out.e)
        return out

    def update_rows(self, rows, fresh):
        """Write the values of `fresh` (a stage of the cases `rows`) into these rows.

        The state rows are expected to hold their new values already (the
        integrator writes its state first). Every other array is replaced by
        an updated copy, so arrays shared with other stages are left alone.
        """
        self.dx[:, rows] = fresh.dx

        def patched(old, new):
            out = np.array(old, dtype=float, copy=True)
            out[rows] = new
            return out

        self.y = [patched(a, b) for a, b in zip(self.y, fresh.y, strict=True)]
        self.u = [patched(a, b) for a, b in zip(self.u, fresh.u, strict=True)]
        self.e = [patched(a, b) for a, b in zip(self.e, fresh.e, strict=True)]
        if self._r is not None:
            self._r = [patched(a, b) for a, b in zip(self._r, fresh.r, strict=True)]
        self._values = self.plan.values(self.x, self.leader, self.u, self.e)
        self._cache = {}


class LoopPlan:
    """Per-row coefficient lists of a `LoopView`, evaluated elementwise.

    Parameters
    ----------
    view : avsat.loopview.LoopView

    Examples
    --------
    The plan gives the view's own right-hand side:

    >>> import numpy as np
    >>> from avsat.loopplan import plan_for
    >>> from avsat.scenarios import default_model
    >>> view = default_model(accel=True, velocity=True).view
    >>> x, leader = np.array([[1.0], [2.0]]), (np.array([3.0]), np.array([0.5]), None)
    >>> stage = plan_for(view).evaluate(x, leader, [])
    >>> reference = view.evaluate(x, [[3.0], [0.5], [0.0]], signals=["a_cmd"])
    >>> bool(np.allclose(stage.dx, reference["dx"], rtol=1e-15, atol=0))
    True
    >>> float(stage["a_cmd"][0]), float(reference["a_cmd"][0])
    (-1.0, -1.0)
    """

    def __init__(self, view):
        self.view = view
        n, m, q = view.n_states, view.m, view.q
        self.n_states, self.m, self.q = n, m, q
        self.saturations = tuple(view.saturation_objects)
        self.y_terms = [_terms(n, view.C_y[i], view.D_y[i]) for i in range(m)]
        self.r_terms = [_terms(n, view.C_r[k], view.D_r[k]) for k in range(q)]
        self.dx_terms = [_terms(n, view.A[a], view.B[a]) for a in range(n)]
        self._signal_terms = {name: _terms(n, c, d)
                              for name, (c, d) in view.signal_rows.items()}
        used = np.zeros(N_LEADER, dtype=bool)
        for matrix in (view.B, view.D_y, view.D_r,
                       *(d[None, :] for _, d in view.signal_rows.values())):
            if matrix.size:
                used |= np.any(matrix[:, :N_LEADER] != 0, axis=0)
        #: Which of (p_lead, v_lead, a_lead) the loop reads.
        self.uses_leader = tuple(bool(v) for v in used)
        self.state_index = {label: i for i, label in enumerate(view.state_labels)}
        #: Per saturation, the state that is its input (coefficient 1, nothing
        #: else), or None: its values inside a step come from the dense output.
        self.input_state = [terms[0][0] if len(terms) == 1 and terms[0][1] == 1.0
                            and terms[0][0] < n else None for terms in self.y_terms]
        self._derived = {}
        for i, label in enumerate(view.state_labels):
            self._derived["d_" + label] = ("dx", i)
            self._derived[label] = ("x", i)
        for i, name in enumerate(view.saturation_inputs):
            self._derived.setdefault(name, ("y", i))
        for i, name in enumerate(view.saturation_outputs):
            self._derived.setdefault(name, ("u", i))
        for k, name in enumerate(view.delay_outputs):
            self._derived.setdefault(name, ("e", k))
        for k, name in enumerate(view.delay_inputs):
            self._derived.setdefault(name, ("r", k))
        for k, name in enumerate(("p_lead", "v_lead", "a_lead")):
            self._derived.setdefault(name, ("leader", k))
        self._degrees, self._moves_states = _relative_degrees(view)
        self._core = _compiled_core(self)
        #: Largest eigenvalue magnitude over the loop's modes [1/s], set by
        #: `avsat.fastsim.default_max_step` at first use.
        self.fastest_rate = None

    # -- evaluation --------------------------------------------------------------
    def values(self, x, leader, u, e):
        """The value slots: states, leader, saturation outputs, delay outputs."""
        return [*x, *leader, *u, *e]

    def evaluate(self, x, leader, delayed):
        """The loop's signals at states `x` (n_states, ...).

        Parameters
        ----------
        x : ndarray, shape (n_states, ...)
        leader : tuple
            ``(p_lead, v_lead, a_lead)``, arrays broadcasting against a row
            of `x`; an entry the loop does not use (`uses_leader`) may be
            None.
        delayed : sequence of ndarray
            The q delay outputs.

        Returns
        -------
        Stage
        """
        y, u, dx = self._core(x, leader, delayed)
        values = [*x, *leader, *u, *delayed]
        return Stage(self, x, dx, y, u, leader, list(delayed), values)

    def derivative(self, x, leader, delayed):
        """``x'`` alone (the inner Runge-Kutta stages): `evaluate`'s ``dx``."""
        return self._core(x, leader, delayed)[2]

    def knows(self, name):
        return name in self._derived or name in self._signal_terms

    def signal_source(self, name):
        """Where a named signal comes from: ``(kind, index)`` or ``('row', terms)``.

        ``kind`` is a `Stage` array (``'x'``, ``'dx'``, ``'y'``, ``'u'``,
        ``'e'``, ``'r'`` or ``'leader'``) and ``index`` its row; a signal of
        the view's `signal_rows` is a row of ``(slot, coefficient)`` terms
        over the value slots (states, leader, saturation outputs, delay
        outputs), summed left to right.

        Examples
        --------
        >>> from avsat.scenarios import default_model
        >>> plan = plan_for(default_model(accel=True).view)
        >>> plan.signal_source("p"), plan.signal_source("a_cmd")
        (('x', 1), ('y', 0))
        """
        derived = self._derived.get(name)
        if derived is not None:
            return derived
        terms = self._signal_terms.get(name)
        if terms is None:
            raise KeyError(f"{name!r} is not a signal of the loop")
        return ("row", terms)

    def signal(self, stage, name):
        """A named signal of a `Stage` (see `Stage`)."""
        derived = self._derived.get(name)
        if derived is not None:
            kind, index = derived
            if kind == "r":
                return stage.r[index]
            if kind == "leader":
                value = stage.leader[index]
                return np.zeros(stage.x.shape[1:]) if value is None else value
            return getattr(stage, kind)[index]
        terms = self._signal_terms.get(name)
        if terms is None:
            raise KeyError(f"{name!r} is not a signal of the loop")
        return _combine(stage._values, terms, stage.x.shape[1:])

    # -- structure -----------------------------------------------------------------
    def relative_degree(self, source, delay):
        """How many integrations separate a source from a delay input.

        Parameters
        ----------
        source : ('u', i) or ('e', k)
            The output of saturation i or of delay k.
        delay : int
            The delay whose input is looked at.

        Returns
        -------
        int
            0 when the delay input depends on the source statically
            (through gains and saturations; for a delay output, a chain of
            delays), 1 through one state, 2 through
            two; `UNTRACKED` (3) for more or for no path. A kink of the
            source (a saturation switch) is a kink of the delay input at
            degree 0, a jump of its second derivative (a *bend*) at degree
            1; a jump of the source (a delay output at the arrival of the
            jump at t = 0) is a jump at degree 0, a kink at degree 1 and a
            bend at degree 2. The
            paths are structural (a saturation counted as passing its input),
            so a path cancelled numerically still counts.
        """
        return int(self._degrees[delay, self._column(source)])

    def moves_states(self, source):
        """Whether ``x'`` depends on a source (as in `relative_degree`) statically.

        A delay output that feeds only other delay inputs (the first delay of
        a chain through a static block) does not: its kinks and jumps reach
        the states only through the later delays.
        """
        return bool(self._moves_states[self._column(source)])

    def _column(self, source):
        kind, index = source
        return N_LEADER + index + (self.m if kind == "e" else 0)


def _relative_degrees(view):
    """Per (delay input, source column) the structural relative degree (see above)."""
    n, m, q = view.n_states, view.m, view.q
    n_src = view.n_sources
    sat0 = N_LEADER
    # Static dependence of each saturation output on the sources and states,
    # closed along the evaluation order (a saturation passes its input).
    on_source = np.zeros((m, n_src), dtype=bool)
    on_state = np.zeros((m, n), dtype=bool)
    for i in range(m):
        on_source[i] = view.D_y[i] != 0
        on_state[i] = view.C_y[i] != 0
        for j in range(i):
            if view.D_y[i, sat0 + j] != 0:
                on_source[i] |= on_source[j]
                on_state[i] |= on_state[j]
        on_source[i, sat0 + i] = True

    def closed(C, D):
        """Static dependence of rows (C, D) on the sources and on the states."""
        sources = D != 0
        states = C != 0
        for j in range(m):
            through = D[:, sat0 + j] != 0
            sources = sources | (through[:, None] & on_source[j][None, :])
            states = states | (through[:, None] & on_state[j][None, :])
        return sources, states

    r_source, r_state = closed(view.C_r, view.D_r)          # (q, n_src), (q, n)
    dx_source, dx_state = closed(view.A, view.B)            # (n, n_src), (n, n)
    degrees = np.full((q, n_src), UNTRACKED, dtype=np.int64)
    reach = r_state.astype(np.int64)                        # r <- x, one state back
    for degree in range(UNTRACKED):
        if degree == 0:
            hit = r_source
        else:
            hit = (reach @ dx_source.astype(np.int64)) > 0
            reach = ((reach @ dx_state.astype(np.int64)) > 0).astype(np.int64)
        degrees = np.where(hit & (degrees == UNTRACKED), degree, degrees)
    return degrees, dx_source.any(axis=0)
