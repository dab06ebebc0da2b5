"""The fast backend's steps of a delay-free loop, compiled with numba (optional).

`avsat.fastsim.BatchIntegrator` takes each Runge-Kutta step with numpy over
the whole batch, then redoes, in pieces split at the crossing times, the
steps of the cases whose saturations switched. On a large batch some case
switches in almost every step, and that redo (a few hundred numpy calls on a
few cases) was most of a map's cost. `step_kernel` gives a function that
does the same arithmetic case by case in one compiled loop: any number of
steps per call (a whole period in `BatchIntegrator.advance_summed`), each
with the sample at its end and, where a limit was crossed, the same cubic
root and the same pieces, and the period sums of the watched signals added
as it goes (`avsat.steady_state.PeriodSums`' sums, in the same order). It
makes a few arrays per call, not hundreds of temporaries per step, so its
cost does not depend on how the process returns freed memory (dask's
workers set ``MALLOC_TRIM_THRESHOLD_``, which slowed the numpy step's large
temporaries: see ``benchmarks/README.md``).

How it is built
    The kernel is Python source written from the loop's `LoopPlan`: one
    straight line of scalar operations per equation, the nonzero
    coefficients read from an array argument. Loops with the same
    structure (which coefficients are nonzero, which limits are finite,
    which saturation inputs are states, which signals are summed) share one
    kernel, whatever their gains and limits. The source goes into a file
    under `cache_directory`, so that numba's on-disk cache keeps the machine
    code across processes (one compilation per structure and machine, a few
    seconds). Each use marks the kernel (a ``.used`` file beside the source,
    whose own time numba's cache checks); a kernel unused for
    `KERNEL_MAX_AGE_DAYS` (the source of an older avsat, or of a loop
    structure no longer run) is removed with its machine code the next
    time a new kernel is written.

Numbers
    Every sum is taken in the order of `LoopPlan` (the order of its own
    generated numpy code), and every Runge-Kutta, Hermite and Newton
    formula is the one of `avsat.fastsim`, operation for operation. Inside a
    split step the leader is ``sin`` and ``cos`` of the phase, from the C
    library here and from numpy's routines there; where those differ in the
    last bit, so do the results (the tests bound the difference). A case's
    values never depend on its batch.

Scope
    Loops without delays, evaluated through their `LoopPlan`, whose kernel
    is short enough to compile in seconds (`worth_compiling`: the
    single-vehicle loops, not a platoon's string, unless ``compiled=True``).
    A loop with a delay (its delay lines record kinks and arrivals across
    steps) and a seed model whose `evaluate` is redefined take the numpy
    step.

numba is an optional dependency (``pip install "avsat[compiled]"``, and in
the test extra); `available` says whether it can be imported, and
`by_default` whether integrators use it unless told (``AVSAT_COMPILED=0``
in the environment turns the default off).
"""

import hashlib
import importlib.util
import math
import os
import sys
import tempfile
import time
import weakref
from pathlib import Path

import numpy as np

from .delayline import MIN_PIECE

__all__ = ["DEFAULT_MAX_LINES", "DELAYED", "KERNEL_MAX_AGE_DAYS", "available",
           "by_default", "cache_directory", "checked_choice", "kernel_arguments",
           "kernel_source", "period_sums", "prune_kernels", "step_kernel",
           "worth_compiling"]

try:
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

#: Kernels built in this process, by source.
_KERNELS = {}
#: Kernel sources per plan, by watched signals (`kernel_source`).
_SOURCES = weakref.WeakKeyDictionary()


def available():
    """True where numba can be imported (the compiled step can run)."""
    return numba is not None


#: The longest kernel source (written out) compiled unless asked for
#: (``compiled=True``). Compiling takes longer than the lines grow: on this
#: machine, loaded, a 700-line kernel (a 2-vehicle platoon) took 23 s and a
#: 2,500-line one (ten vehicles) 131 s (76 s idle, 44 s in the called form of
#: `kernel_source`), against a few seconds for the 250-550 lines of the
#: single-vehicle loops; a larger loop takes the numpy step by default.
DEFAULT_MAX_LINES = 600

#: Days a cached kernel may go unused before it is removed (`prune_kernels`).
KERNEL_MAX_AGE_DAYS = 30


def worth_compiling(plan):
    """Whether a delay-free loop's kernel is small enough to compile unasked.

    Its source written out, without watched signals, has at most
    `DEFAULT_MAX_LINES` lines (a longer one is compiled in the called form,
    `kernel_source`, but even so takes tens of seconds).
    """
    return _written_lines(plan) <= DEFAULT_MAX_LINES


def by_default():
    """Whether integrators use the compiled step unless told (``compiled=None``).

    Where numba is installed, unless the environment sets
    ``AVSAT_COMPILED=0`` (for example to time the numpy step).
    """
    return available() and os.environ.get("AVSAT_COMPILED", "1").strip() != "0"


#: Why a loop with a delay takes the numpy step (`checked_choice`).
DELAYED = "a loop with a delay takes the numpy step"


def checked_choice(compiled, refused=None):
    """The ``compiled`` argument of the simulators and integrators, checked.

    Parameters
    ----------
    compiled : None, True or False
        None (the default) takes the kernel where numba is installed, the
        loop has no delay and its kernel compiles in seconds
        (`worth_compiling`), unless ``AVSAT_COMPILED=0``; True takes it
        whatever its size; False takes the numpy step.
    refused : str, optional
        Why this loop must take the numpy step (`DELAYED` for a loop, or a
        vehicle of a string, with a delay); True is refused with it.

    Returns
    -------
    None or bool
        `compiled`; True only where the kernel can run.

    Raises
    ------
    ValueError
        For anything else, and for True where the kernel cannot run (no
        numba, or `refused`).

    Examples
    --------
    >>> checked_choice(False), checked_choice(None, refused=DELAYED)
    (False, None)
    """
    if compiled is None:
        return None
    if not isinstance(compiled, (bool, np.bool_)):
        raise ValueError(f"compiled must be None, True or False, not {compiled!r}")
    if not compiled:
        return False
    if refused is None and not available():
        refused = "numba is not installed (pip install 'avsat[compiled]')"
    if refused is not None:
        raise ValueError(f"compiled=True cannot run here: {refused}")
    return True


def cache_directory():
    """Where the kernels' source (and numba's cache of them) is kept.

    ``$AVSAT_CACHE_DIR``, else ``$XDG_CACHE_HOME/avsat`` (``~/.cache/avsat``).
    """
    chosen = os.environ.get("AVSAT_CACHE_DIR")
    if chosen:
        return Path(chosen)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "avsat"


# -- helpers shared by every kernel (plain njit functions) ---------------------
def _jit(function):
    if numba is None:
        return function
    # error_model 'numpy': a division by zero gives inf or nan, as in numpy
    # (the Newton steps of the cubic root rely on it).
    return numba.njit(cache=True, error_model="numpy", inline="always")(function)


@_jit
def cubic_root(v0, v1, v2, v3, cubic):
    """`avsat.fastsim._cubic_root` of one crossing, the same operations."""
    c0 = (((v0 * cubic[0, 0] + v1 * cubic[0, 1]) + v2 * cubic[0, 2]) + v3 * cubic[0, 3])
    c1 = (((v0 * cubic[1, 0] + v1 * cubic[1, 1]) + v2 * cubic[1, 2]) + v3 * cubic[1, 3])
    c2 = (((v0 * cubic[2, 0] + v1 * cubic[2, 1]) + v2 * cubic[2, 2]) + v3 * cubic[2, 3])
    c3 = (((v0 * cubic[3, 0] + v1 * cubic[3, 1]) + v2 * cubic[3, 2]) + v3 * cubic[3, 3])
    theta = v0 / (v0 - v3)
    twice = 2 * c2
    for _ in range(4):
        poly = c0 + theta * (c1 + theta * (c2 + theta * c3))
        slope = c1 + theta * (twice + theta * 3 * c3)
        candidate = theta - poly / slope
        if np.isfinite(candidate):
            theta = min(max(candidate, 0.0), 1.0)
    return theta


@_jit
def sort_cuts(cuts):
    """Sort a few cut positions in place; return how many are below 1."""
    for i in range(1, cuts.shape[0]):
        value = cuts[i]
        j = i - 1
        while j >= 0 and cuts[j] > value:
            cuts[j + 1] = cuts[j]
            j -= 1
        cuts[j + 1] = value
    count = 0
    while count < cuts.shape[0] and cuts[count] < 1.0:
        count += 1
    return count


@_jit
def leader_at(theta, k, n_steps, amp, speed, accel):
    """The leader at ``t = (k + theta) h``, as `BatchIntegrator._rows_leader`."""
    angle = (2 * np.pi / n_steps) * ((k % n_steps) + theta)
    sin = np.sin(angle)
    return amp * sin, speed * np.cos(angle), accel * sin


def _period_sums(samples, weights, phases, weighted, square):
    """`avsat.steady_state.PeriodSums`'s sums over buffered samples, in order.

    ``weighted[i, j] += samples[r, i] * weights[phases[r], j]`` and
    ``square += samples[r, 0] ** 2`` for r = 0, 1, ... : per case the same
    products and additions in the same order as numpy's, without the
    temporaries.
    """
    rows, count, size = samples.shape
    for i in range(count):
        for j in range(3):
            total = weighted[i, j]
            for r in range(rows):
                weight = weights[phases[r], j]
                sample = samples[r, i]
                for c in range(size):
                    total[c] = total[c] + sample[c] * weight
    for r in range(rows):
        sample = samples[r, 0]
        for c in range(size):
            square[c] = square[c] + sample[c] * sample[c]


period_sums = (numba.njit(cache=True)(_period_sums) if numba is not None
               else _period_sums)


# -- the generated source --------------------------------------------------------
class _Writer:
    """Scalar source of a plan's equations, with variable names per stage."""

    def __init__(self, plan, watched=(), called=False):
        self.plan = plan
        self.called = called
        self.n, self.m = plan.n_states, plan.m
        self.gains = []          # coefficient values in order of appearance
        self.rows = [self._row(terms) for terms in plan.y_terms]
        self.dx_rows = [self._row(terms) for terms in plan.dx_terms]
        self.finite = [(math.isfinite(float(s.lower)), math.isfinite(float(s.upper)))
                       for s in plan.saturations]
        self.watched = [self._watch(name) for name in watched]

    def _watch(self, name):
        """A signal of `LoopPlan.signal`: ``(kind, index)`` or a row of terms."""
        kind, index = self.plan.signal_source(name)
        if kind in ("e", "r"):
            raise ValueError(f"{name!r} is a delay signal: the loop has none")
        return (kind, self._row(index)) if kind == "row" else (kind, index)

    def signal(self, w, x, leader, y, u, dx):
        """The expression of watched signal w at a stage (name prefixes)."""
        kind, index = self.watched[w]
        if kind == "row":
            return self._sum(index, self._namer(x, leader, u))
        if kind == "leader":
            # numpy's stage reads zeros for a leader signal the loop does not use
            return leader[index] if self.plan.uses_leader[index] else "0.0"
        return {"x": x, "dx": dx, "y": y, "u": u}[kind] + str(index)

    def _row(self, terms):
        """``[(slot, gain index)]`` of a row of `LoopPlan` terms.

        Every coefficient is a multiplication, a unit one included: ``1 * v``
        is v and ``t + (-1) * v`` is ``t - v`` exactly, so the sums equal
        numpy's, and loops that differ only in their gains share a kernel.
        """
        row = []
        for slot, gain in terms:
            row.append((slot, len(self.gains)))
            self.gains.append(gain)
        return row

    @staticmethod
    def _sum(row, name):
        if not row:
            return "0.0"
        (slot, g), *rest = row
        text = f"g{g} * {name(slot)}"
        for slot, g in rest:
            text = f"({text} + g{g} * {name(slot)})"
        return text

    def _namer(self, x, leader, u):
        n = self.n

        def name(slot):
            if slot < n:
                return f"{x}{slot}"
            if slot < n + 3:
                return leader[slot - n]
            return f"{u}{slot - n - 3}"
        return name

    def evaluate(self, x, leader, y, u, dx, indent):
        """Lines computing y, u, dx (name prefixes) from states x and a leader.

        Written out, or in the called form one call of the kernel's `stage`
        function (`stage_source`).
        """
        if self.called:
            inputs = [f"{x}{a}" for a in range(self.n)] + list(leader)
            return [f"{' ' * indent}{self._outputs(y, u, dx)} = stage("
                    f"{', '.join(inputs)}, gains, lower, upper)"]
        return self._written(x, leader, y, u, dx, indent)

    def _outputs(self, y, u, dx):
        """What one evaluation gives, in `stage`'s order: y's, u's, then dx's."""
        return ", ".join([f"{y}{i}" for i in range(self.m)]
                         + [f"{u}{i}" for i in range(self.m)]
                         + [f"{dx}{a}" for a in range(self.n)])

    def stage_source(self):
        """The called form's `stage` function: `evaluate`'s lines, written
        out once (the same operations, so the same numbers)."""
        states = ", ".join(f"s{a}" for a in range(self.n))
        lines = ["", "", "@njit(cache=True, error_model='numpy')",
                 f"def stage({states}, lp, lv, la, gains, lower, upper):"]
        used = sorted({g for row in self.rows + self.dx_rows for _, g in row})
        lines += [f"    g{g} = gains[{g}]" for g in used]
        for i, (low, high) in enumerate(self.finite):
            if low:
                lines.append(f"    lo{i} = lower[{i}]")
            if high:
                lines.append(f"    hi{i} = upper[{i}]")
        lines += self._written("s", ("lp", "lv", "la"), "y", "u", "d", 4)
        lines.append(f"    return {self._outputs('y', 'u', 'd')}")
        return lines

    def _written(self, x, leader, y, u, dx, indent):
        """`evaluate`'s lines, written out."""
        name = self._namer(x, leader, u)
        pad = " " * indent
        lines = []
        for i, row in enumerate(self.rows):
            lines.append(f"{pad}{y}{i} = {self._sum(row, name)}")
            lines.append(f"{pad}{u}{i} = {y}{i}")
            low, high = self.finite[i]
            # minimum(maximum(y, lower), upper), NaN passed on, as numpy clips
            if low:
                lines.append(f"{pad}if {u}{i} < lo{i}:\n{pad}    {u}{i} = lo{i}")
            if high:
                lines.append(f"{pad}if {u}{i} > hi{i}:\n{pad}    {u}{i} = hi{i}")
        for a, row in enumerate(self.dx_rows):
            lines.append(f"{pad}{dx}{a} = {self._sum(row, name)}")
        return lines

    def states(self, target, expression, indent):
        """``target{a} = expression`` for every state a (``{a}`` in `expression`)."""
        return [f"{' ' * indent}{target}{a} = {expression.format(a=a)}"
                for a in range(self.n)]


def _hermite_coefficients(theta):
    """`avsat.fastsim.hermite`'s four weights at theta, as Python computes them."""
    t2 = theta * theta
    t3 = t2 * theta
    return (2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + theta, -2 * t3 + 3 * t2, t3 - t2)


_HEAD = """\
import numpy as np
from numba import njit
from avsat.compiled import cubic_root, leader_at, sort_cuts


@njit(cache=True, error_model='numpy')
def advance(x0, dx0, y0, u0, amplitude, speed_amplitude, accel_amplitude, h, k,
            count, n_steps, sin_table, cos_table, cubic, gains, lower, upper,
            bounds, min_piece, weights, weighted, square, record, record_x,
            record_dx, x1, dx1, y1, u1):
    size = x0.shape[1]
    splits = 0
"""

#: Cases per block: a block takes all its steps before the next block
#: starts (its working set stays in the cache), and each step goes through
#: the block's cases in turn, whose independent arithmetic overlaps.
BLOCK = 64

_STEP = """\
for first in range(0, size, BLOCK):
    for s in range(count):
        kk = k + s
        j_now = (2 * kk) % (2 * n_steps)
        j_mid = (2 * kk + 1) % (2 * n_steps)
        j_end = (2 * kk + 2) % (2 * n_steps)
        sin_now, cos_now = sin_table[j_now], cos_table[j_now]
        sin_mid, cos_mid = sin_table[j_mid], cos_table[j_mid]
        sin_end, cos_end = sin_table[j_end], cos_table[j_end]
        for c in range(first, min(first + BLOCK, size)):
            amp, speed, accel = amplitude[c], speed_amplitude[c], accel_amplitude[c]
            hc = h[c]
            half = 0.5 * hc
            sixth = hc / 6
            p_mid, v_mid, a_mid = amp * sin_mid, speed * cos_mid, accel * sin_mid
            p_end, v_end, a_end = amp * sin_end, speed * cos_end, accel * sin_end
"""

#: The pieces of a split step (`BatchIntegrator._substep`), after the cuts.
_PIECE = """\
start = 0.0
for piece in range(n_cuts + 1):
    stop = cuts[piece] if piece < n_cuts else 1.0
    length = stop - start
    middle = start + 0.5 * length
    piece_h = length * hc
    half_piece = 0.5 * piece_h
    sixth_piece = piece_h / 6
"""

_LEADER_AT = "pl, vl, al = leader_at({}, kk, n_steps, amp, speed, accel)"


def _indent(text, spaces):
    pad = " " * spaces
    return [pad + line for line in text.splitlines()]


def _source(writer, switches):
    """The module source of the kernel of one loop structure (and watch list)."""
    n, m, watched = writer.n, writer.m, len(writer.watched)
    mid, end = ("p_mid", "v_mid", "a_mid"), ("p_end", "v_end", "a_end")
    now = ("p_now", "v_now", "a_now")
    body = _HEAD.splitlines()
    body += [f"    g{g} = gains[{g}]" for g in range(len(writer.gains))]
    body += [f"    lo{i}, hi{i} = lower[{i}], upper[{i}]" for i in range(m)]
    body += [f"    b{s} = bounds[{s}]" for s in range(len(switches))]
    body.append(f"    cuts = np.empty({len(switches)})")
    # x1, dx1, y1, u1 hold each case's current grid point from here on
    body.append("    x1[:], dx1[:], y1[:], u1[:] = x0, dx0, y0, u0")
    body += _indent(_STEP.replace("BLOCK", str(BLOCK)), 4)
    pad = 16
    body += writer.states("X", "x1[{a}, c]", pad)
    body += writer.states("F", "dx1[{a}, c]", pad)
    body += [f"{' ' * pad}YB{i}, UB{i} = y1[{i}, c], u1[{i}, c]" for i in range(m)]
    body.append(" " * pad + "if record:")
    for a in range(n):
        body.append(f"{' ' * pad}    record_x[{a}, c, s] = X{a}")
        body.append(f"{' ' * pad}    record_dx[{a}, c, s] = F{a}")
    if watched:
        # the sample at grid point kk into the period's sums (`PeriodSums.add`)
        body.append(f"{' ' * pad}p_now, v_now = amp * sin_now, speed * cos_now")
        body.append(f"{' ' * pad}a_now = accel * sin_now")
        for w in range(watched):
            value = writer.signal(w, "X", now, "YB", "UB", "F")
            body.append(f"{' ' * pad}W{w} = {value}")
            for j in range(3):
                body.append(f"{' ' * pad}weighted[{w}, {j}, c] = "
                            f"weighted[{w}, {j}, c] + W{w} * weights[s, {j}]")
        body.append(f"{' ' * pad}square[c] = square[c] + W0 * W0")
    body += writer.states("S", "X{a} + half * F{a}", pad)
    body += writer.evaluate("S", mid, "Y", "U", "K2_", pad)
    body += writer.states("S", "X{a} + half * K2_{a}", pad)
    body += writer.evaluate("S", mid, "Y", "U", "K3_", pad)
    body += writer.states("S", "X{a} + hc * K3_{a}", pad)
    body += writer.evaluate("S", end, "Y", "U", "K4_", pad)
    body += writer.states("E", "X{a} + sixth * (((F{a} + 2 * K2_{a}) + 2 * K3_{a})"
                          " + K4_{a})", pad)
    body += writer.evaluate("E", end, "YE", "UE", "FE", pad)
    if switches:
        for s, (i, _) in enumerate(switches):
            body.append(f"{' ' * pad}C{s} = (YB{i} > b{s}) != (YE{i} > b{s})")
        crossed = " or ".join(f"C{s}" for s in range(len(switches)))
        body.append(f"{' ' * pad}if {crossed}:")
        body.append(f"{' ' * pad}    splits += 1")
        body += _indent("\n".join(_split_source(writer, switches, end)), pad + 4)
    for a in range(n):
        body.append(f"{' ' * pad}x1[{a}, c], dx1[{a}, c] = E{a}, FE{a}")
    for i in range(m):
        body.append(f"{' ' * pad}y1[{i}, c], u1[{i}, c] = YE{i}, UE{i}")
    body.append("    if record:")
    for a in range(n):
        body.append(f"        record_x[{a}, :, count] = x1[{a}]")
        body.append(f"        record_dx[{a}, :, count] = dx1[{a}]")
    body.append("    return splits")
    if writer.called:
        body += writer.stage_source()
    return "\n".join(body) + "\n"


def _split_source(writer, switches, end):
    """Lines (indent 0) that redo case c's step in pieces split at its crossings.

    `BatchIntegrator._split_at_switches` for one case; E and FE, YE, UE end
    up holding the end of the split step and its resampled grid point.
    """
    input_state, lead = writer.plan.input_state, ("pl", "vl", "al")
    body = []
    # Saturation inputs at theta = 1/3, 2/3 from the Hermite dense output:
    # the state itself, or through the loop where a crossed one is not a state.
    through_loop = " or ".join(f"C{s}" for s, (i, _) in enumerate(switches)
                               if input_state[i] is None) or "False"
    body.append(f"direct = not ({through_loop})")
    for third, theta in ((1, 1 / 3), (2, 2 / 3)):
        w = [repr(value) for value in _hermite_coefficients(theta)]
        body += writer.states("H", f"{w[0]} * X{{a}} + {w[1]} * hc * F{{a}} + "
                              f"{w[2]} * E{{a}} + {w[3]} * hc * FE{{a}}", 0)
        body.append("if direct:")
        for i, state in enumerate(input_state):
            value = "0.0" if state is None else f"H{state}"
            body.append(f"    I{third}_{i} = {value}")
        body.append("else:")
        body.append("    " + _LEADER_AT.format(repr(theta)))
        body += writer.evaluate("H", lead, f"I{third}_", "V", "J", 4)
    for s, (i, _) in enumerate(switches):
        body += f"""\
cuts[{s}] = 1.0
if C{s}:
    theta = cubic_root(YB{i} - b{s}, I1_{i} - b{s}, I2_{i} - b{s},
                       YE{i} - b{s}, cubic)
    if theta > min_piece and theta < 1 - min_piece:
        cuts[{s}] = theta""".splitlines()
    body.append("n_cuts = sort_cuts(cuts)")
    body += writer.states("P", "X{a}", 0)
    body += _PIECE.splitlines()
    body.append("    if piece > 0:")
    body.append("        " + _LEADER_AT.format("start"))
    body += writer.evaluate("P", lead, "V", "W", "Q1_", 8)
    body.append("    else:")
    body += writer.states("Q1_", "F{a}", 8)
    body.append("    " + _LEADER_AT.format("middle"))
    body += writer.states("S", "P{a} + half_piece * Q1_{a}", 4)
    body += writer.evaluate("S", lead, "V", "W", "Q2_", 4)
    body += writer.states("S", "P{a} + half_piece * Q2_{a}", 4)
    body += writer.evaluate("S", lead, "V", "W", "Q3_", 4)
    body.append("    " + _LEADER_AT.format("start + length"))
    body += writer.states("S", "P{a} + piece_h * Q3_{a}", 4)
    body += writer.evaluate("S", lead, "V", "W", "Q4_", 4)
    body += writer.states("P", "P{a} + sixth_piece * (((Q1_{a} + 2 * Q2_{a})"
                          " + 2 * Q3_{a}) + Q4_{a})", 4)
    body.append("    start = stop")
    body += writer.states("E", "P{a}", 0)
    # the resampled grid point (`BatchIntegrator._resample`)
    body += writer.evaluate("E", end, "YE", "UE", "FE", 0)
    return body


def kernel_source(plan, watched=(), *, called=None):
    """The kernel's Python source for a plan and watched signals (kept per plan).

    Both `worth_compiling` and `step_kernel` read it; written once per
    integrator's plan rather than at every batch.

    A kernel of more than `DEFAULT_MAX_LINES` lines written out (a platoon's
    string) is written in the called form by default (``called=None``): the
    equations once, in a `stage` function that every evaluation calls. The
    operations are the same, so are the numbers; numba compiles it in about
    half the time (a ten-truck string: 44 s against 76-88 s), and it ran
    that string's 49-frequency sweep as fast (2.9-3.0 s either way).
    """
    sources = _SOURCES.setdefault(plan, {})
    watched = tuple(watched)
    if called is None:
        called = _written_lines(plan) > DEFAULT_MAX_LINES
    key = (watched, bool(called))
    source = sources.get(key)
    if source is None:
        source = sources[key] = _source(_Writer(plan, watched, called=bool(called)),
                                        _switches(plan))
    return source


def _written_lines(plan):
    """Lines of the plan's kernel written out, without watched signals."""
    return kernel_source(plan, called=False).count("\n")


def _switches(plan):
    """``(saturation index, bound)`` of every finite limit, as `BatchIntegrator`."""
    return [(i, float(bound)) for i, s in enumerate(plan.saturations)
            for bound in (s.lower, s.upper) if math.isfinite(bound)]


def prune_kernels(folder, max_age_days=KERNEL_MAX_AGE_DAYS, *, now=None):
    """Remove the cached kernels unused for `max_age_days`, with numba's files.

    A kernel's use touches its ``.used`` file (not the source: numba's cache
    compares the source's time), so what is removed is the source of an
    older avsat, or of a loop structure not run for that long. Files that
    cannot be removed are left.

    Parameters
    ----------
    folder : path-like
        The kernels' folder (``cache_directory() / 'kernels'``).
    max_age_days : float, optional
        Default `KERNEL_MAX_AGE_DAYS`.
    now : float, optional
        The time [s since the epoch] to measure ages from (default: now).

    Returns
    -------
    list of str
        The names of the kernels removed.
    """
    folder = Path(folder)
    limit = (time.time() if now is None else now) - 86400.0 * max_age_days
    removed = []
    for path in folder.glob("avsat_kernel_*.py"):
        marker = path.with_suffix(".used")
        try:
            last = max(path.stat().st_mtime,
                       marker.stat().st_mtime if marker.exists() else -math.inf)
            if last >= limit:
                continue
            path.unlink()
        except OSError:
            continue
        removed.append(path.stem)
        for leftover in [marker, *(folder / "__pycache__").glob(f"{path.stem}.*")]:
            try:
                leftover.unlink(missing_ok=True)
            except OSError:
                pass
    return removed


def _load(source):
    """The module of a kernel's source: from the cache directory, else in memory."""
    digest = hashlib.sha1(source.encode()).hexdigest()[:16]
    name = f"avsat_kernel_{digest}"
    try:
        folder = cache_directory() / "kernels"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{name}.py"
        if not path.exists() or path.read_text() != source:
            # written whole then renamed, so a concurrent process never reads half
            with tempfile.NamedTemporaryFile("w", dir=folder, delete=False,
                                             suffix=".tmp") as handle:
                handle.write(source)
            os.replace(handle.name, path)
            prune_kernels(folder)
        path.with_suffix(".used").touch()   # marks the use (`prune_kernels`)
    except OSError:
        namespace = {}
        # no writable cache: compiled in memory, once per process
        exec(compile(source.replace("cache=True", "cache=False"), name, "exec"),
             namespace)
        return namespace["advance"]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module.advance


def step_kernel(plan, watched=()):
    """The compiled steps of a delay-free loop's plan (see the module notes).

    Parameters
    ----------
    plan : avsat.loopplan.LoopPlan
    watched : sequence of str, optional
        Signals (`avsat.loopplan.Stage` names) whose period sums the kernel
        adds up, in `avsat.steady_state.PeriodSums` order.

    Returns
    -------
    callable
        ``advance(x0, dx0, y0, u0, amplitude, speed_amplitude,
        accel_amplitude, h, k, count, n_steps, sin_table, cos_table, cubic,
        *kernel_arguments(plan, watched), weights, weighted, square, record,
        record_x, record_dx, x1, dx1, y1, u1)``: `count` steps of every case
        from grid point k, each split at its switching times; the grid
        point k + count into ``x1, dx1, y1, u1``; the samples at k, ...,
        k + count - 1 of the watched signals added to the running sums
        ``weighted`` and ``square`` (weights per sample index); with
        `record`, the states and derivatives at k, ..., k + count into
        ``record_x``, ``record_dx`` (n_states, n_cases, count + 1). Returns
        the number of split steps.

    Examples
    --------
    Two loops that differ only in their gains and limits share a kernel:

    >>> from avsat import CarFollowingModel
    >>> from avsat.loopplan import plan_for
    >>> first = CarFollowingModel(1.3, 2.0, 1.4, accel_limits=(-5.0, 5.0))
    >>> other = CarFollowingModel(0.4, 1.1, 1.7, accel_limits=(-2.0, 3.0))
    >>> step_kernel(plan_for(first.view)) is step_kernel(plan_for(other.view))
    True
    """
    if numba is None:
        raise ImportError("the compiled step needs numba "
                          "(pip install 'avsat[compiled]')")
    if plan.q:
        raise ValueError("the compiled step is for loops without delays")
    source = kernel_source(plan, watched)
    kernel = _KERNELS.get(source)
    if kernel is None:
        kernel = _KERNELS[source] = _load(source)
    return kernel


def kernel_arguments(plan, watched=()):
    """The plan's numbers as `step_kernel` reads them: gains, limits, bounds."""
    writer = _Writer(plan, watched)
    return (np.array(writer.gains, dtype=float),
            np.array([float(s.lower) for s in plan.saturations]),
            np.array([float(s.upper) for s in plan.saturations]),
            np.array([bound for _, bound in _switches(plan)]), MIN_PIECE)
