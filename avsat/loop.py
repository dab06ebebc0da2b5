"""A saturated car-following loop composed from blocks, connected by signal name.

`SaturatedLoop` takes a list of blocks, as `control.interconnect` does:

* python-control LTI systems (`control.StateSpace` or
  `control.TransferFunction`, continuous time) with named inputs and outputs;
* `SaturationBlock`: ``output = saturation(input)``, an `avsat.Saturation`;
* `DelayBlock`: ``output(t) = input(t - seconds)``, exact in the frequency
  domain and in simulation (a Padé approximant appears only in
  `SaturatedLoop.nonlinear_system`).

The exogenous signals are the predecessor's oscillatory position, speed and
acceleration, ``p_lead``, ``v_lead`` and ``a_lead`` (any of them). The
follower's oscillatory position ``p`` is required; its speed ``v`` and its
realised acceleration ``a`` are used where present (a platoon feeds them to
the next vehicle). ``F = P / P_lead`` as for the seed's loop.

Every analysis reads one compiled view of the loop, `SaturatedLoop.view`
(`avsat.loopview.LoopView`): the loop in linear-fractional form, an LTI part
from (leader signals, saturation outputs, delay outputs) to (signals,
saturation inputs, delay inputs), the saturation table in evaluation order
and the delay lines. The python-control systems are built from the blocks
themselves.

A loop that cannot be used is refused with a `ValueError` that names the
block and the signal: a block that is not LTI or not one of avsat's, a
discrete-time block, a signal that no block produces or that two blocks
produce, no ``p``, or an algebraic loop (a signal that depends on itself
through blocks with direct feedthrough). Delays may follow each other
through static blocks (a sensor delay, a static controller, an actuation
delay); a *cycle* of delays through static paths, where a delay input
depends on its own value one round of delays earlier (a neutral delay
loop), is refused when the view is built, naming the delay blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import control as ct
import numpy as np
from scipy import linalg
from scipy import signal as sps

from .nonlinear import Saturation

if TYPE_CHECKING:
    from collections.abc import Iterable

    import numpy.typing as npt

    from .loopview import LoopView

__all__ = ["LEADER_SIGNALS", "DelayBlock", "SaturatedLoop", "SaturationBlock"]

#: The exogenous signals, in the column order of every leader vector.
LEADER_SIGNALS = ("p_lead", "v_lead", "a_lead")
#: The follower's signals that the loop may provide (``p`` is required).
FOLLOWER_SIGNALS = ("p", "v", "a")


def _signal_name(owner, role, value):
    if not isinstance(value, str) or not value:
        raise ValueError(f"{owner}: {role} must be a non-empty signal name, "
                         f"got {value!r}")
    return value


@dataclass(frozen=True)
class SaturationBlock:
    """A static saturation in a `SaturatedLoop`: ``output = saturation(input)``.

    Parameters
    ----------
    saturation : Saturation
        The limits; an unbounded one is the identity.
    input, output : str
        Signal names.
    name : str, optional
        Block name (default ``'sat_<output>'``); the name of the
        python-control subsystem and the key of the saturation in every
        result.

    Examples
    --------
    >>> import avsat
    >>> block = avsat.SaturationBlock(avsat.Saturation(-3, 2), "a_cmd", "a")
    >>> block.name
    'sat_a'
    """

    saturation: Saturation
    input: str
    output: str
    name: str | None = None

    def __post_init__(self) -> None:
        owner = f"SaturationBlock {self.name!r}" if self.name else "SaturationBlock"
        if not isinstance(self.saturation, Saturation):
            raise ValueError(f"{owner}: saturation must be an avsat.Saturation, "
                             f"got {self.saturation!r}")
        _signal_name(owner, "input", self.input)
        _signal_name(owner, "output", self.output)
        if self.name is None:
            object.__setattr__(self, "name", f"sat_{self.output}")
        elif not isinstance(self.name, str) or not self.name:
            raise ValueError(f"SaturationBlock: name must be a non-empty string, "
                             f"got {self.name!r}")


@dataclass(frozen=True)
class DelayBlock:
    """A pure delay in a `SaturatedLoop`: ``output(t) = input(t - seconds)``.

    Exact in the frequency domain (``exp(-j omega seconds)``) and in the fast
    simulator (a history buffer); `SaturatedLoop.nonlinear_system` uses a
    Padé approximant. A delay of 0 is the identity.

    Parameters
    ----------
    seconds : float
        Delay [s], finite and >= 0.
    input, output : str
        Signal names.
    name : str, optional
        Block name (default ``'delay_<output>'``).

    Examples
    --------
    >>> import avsat
    >>> avsat.DelayBlock(0.3, "a_cmd", "a_cmd_delayed").name
    'delay_a_cmd_delayed'
    """

    seconds: float
    input: str
    output: str
    name: str | None = None

    def __post_init__(self) -> None:
        owner = f"DelayBlock {self.name!r}" if self.name else "DelayBlock"
        try:
            seconds = float(self.seconds)
        except (TypeError, ValueError):
            raise ValueError(f"{owner}: seconds must be a real number, "
                             f"got {self.seconds!r}") from None
        if not math.isfinite(seconds) or seconds < 0:
            raise ValueError(f"{owner}: seconds must be finite and >= 0, "
                             f"got {self.seconds!r}")
        object.__setattr__(self, "seconds", seconds)
        _signal_name(owner, "input", self.input)
        _signal_name(owner, "output", self.output)
        if self.name is None:
            object.__setattr__(self, "name", f"delay_{self.output}")
        elif not isinstance(self.name, str) or not self.name:
            raise ValueError(f"DelayBlock: name must be a non-empty string, "
                             f"got {self.name!r}")


if TYPE_CHECKING:
    from typing import TypeAlias

    #: What a `SaturatedLoop` is built from.
    LoopBlock: TypeAlias = ct.LTI | SaturationBlock | DelayBlock


def _check_lti(block, index):
    """The block as a continuous-time `control.StateSpace`, or a ValueError."""
    label = getattr(block, "name", None) or f"#{index}"
    if not isinstance(block, (ct.StateSpace, ct.TransferFunction)):
        raise ValueError(
            f"block {label!r} ({type(block).__name__}) is neither a python-control "
            "LTI system (StateSpace, TransferFunction) nor an avsat "
            "SaturationBlock or DelayBlock")
    if ct.isdtime(block, strict=True):
        raise ValueError(f"block {label!r} is discrete-time (dt={block.dt!r}); "
                         "a SaturatedLoop takes continuous-time blocks only")
    try:
        system = ct.ss(block) if isinstance(block, ct.TransferFunction) else block
    except (ValueError, ct.ControlMIMONotImplemented, np.linalg.LinAlgError) as err:
        raise ValueError(f"block {label!r} has no state-space realisation "
                         f"({err}); is it improper?") from None
    return system


def _state_labels(name, system, taken):
    labels = []
    for label in system.state_labels:
        own = label if not label.startswith("x[") and label not in taken \
            else f"{name}_{label}"
        while own in taken:
            own = "_" + own
        taken.add(own)
        labels.append(own)
    return labels


@dataclass(frozen=True)
class _Lti:
    """An LTI block as the compiler sees it."""

    name: str
    system: object          # control.StateSpace
    inputs: tuple
    outputs: tuple
    states: tuple


class SaturatedLoop:
    """A car-following loop from LTI blocks, saturations and delays.

    Parameters
    ----------
    blocks : sequence
        python-control LTI systems with named signals, `SaturationBlock` and
        `DelayBlock` objects, connected by signal name. Exogenous inputs:
        any of ``p_lead``, ``v_lead``, ``a_lead`` [m, m/s, m/s^2]; the output
        ``p`` [m] is required, ``v`` and ``a`` are used where present.
    name : str, optional
        Name of the python-control systems (default ``'loop'``).

    Raises
    ------
    ValueError
        For a block that cannot be used; the message names the block and
        the signal (see the module docstring).

    Examples
    --------
    The seed's loop with a first-order actuator lag (0.5 s), composed by
    hand:

    >>> import control as ct
    >>> import avsat
    >>> kd, kv, gap, lag = 0.8, 1.0, 1.2, 0.5
    >>> loop = avsat.SaturatedLoop([
    ...     ct.ss([], [], [], [[kd, kv, -kd, -kv - kd * gap]],
    ...           inputs=["p_lead", "v_lead", "p", "v"], outputs=["a_cmd"],
    ...           name="controller"),
    ...     avsat.SaturationBlock(avsat.Saturation(-3, 2), "a_cmd", "a_sat"),
    ...     ct.tf([1], [lag, 1], inputs="a_sat", outputs="a", name="lag"),
    ...     ct.tf([1], [1, 0], inputs="a", outputs="v", name="speed"),
    ...     ct.tf([1], [1, 0], inputs="v", outputs="p", name="position"),
    ... ])
    >>> loop.view.n_states, loop.view.saturation_names
    (3, ('sat_a_sat',))
    >>> round(abs(complex(loop.linear_frequency_response(0.5))), 4)
    0.8819
    """

    _compiled: LoopView | None

    def __init__(self, blocks: Iterable[LoopBlock], name: str | None = None) -> None:
        if name is not None and not isinstance(name, str):
            raise ValueError(f"name must be a string or None, got {name!r}")
        self._name = name or "loop"
        try:
            blocks = tuple(blocks)
        except TypeError:
            raise ValueError(f"blocks must be a sequence of blocks, got {blocks!r}"
                             ) from None
        self._given_blocks = blocks
        self._compiled = None
        self._structure()      # refuse a bad loop now, not at first use

    # -- pickling (process pools) ----------------------------------------------
    _CACHES = ("_loop_blocks", "_structure_cache", "_compiled", "_blocks",
               "_controller_gains")

    def __getstate__(self):
        # python-control systems do not pickle (they hold lambdas), and the
        # caches are rebuilt on first use: keep the blocks as plain matrices.
        state = {key: value for key, value in self.__dict__.items()
                 if key not in self._CACHES}
        if "_given_blocks" in state:
            state["_given_blocks"] = tuple(_portable(b) for b in state["_given_blocks"])
        state["_compiled"] = None
        return state

    def __setstate__(self, state):
        if "_given_blocks" in state:
            state["_given_blocks"] = tuple(_restored(b) for b in state["_given_blocks"])
        self.__dict__.update(state)

    # -- the blocks ----------------------------------------------------------
    @property
    def name(self) -> str:
        """System name."""
        return self._name

    @property
    def loop_blocks(self) -> tuple[LoopBlock, ...]:
        """The blocks of the loop (tuple), as given or as built."""
        cached = self.__dict__.get("_loop_blocks")
        if cached is None:
            cached = self._loop_blocks = tuple(self._build_loop_blocks())
        return cached

    blocks = loop_blocks

    def _build_loop_blocks(self):
        return self._given_blocks

    def _structure(self):
        """Validated structure: (lti, saturations, delays, producers, leaders)."""
        cached = self.__dict__.get("_structure_cache")
        if cached is not None:
            return cached
        lti, saturations, delays = [], [], []
        names, taken_states = set(), set()
        producers = {}
        for index, block in enumerate(self.loop_blocks):
            if isinstance(block, (SaturationBlock, DelayBlock)):
                name, inputs, outputs = block.name, (block.input,), (block.output,)
                (saturations if isinstance(block, SaturationBlock)
                 else delays).append(block)
            else:
                system = _check_lti(block, index)
                name = block.name
                inputs = tuple(system.input_labels)
                outputs = tuple(system.output_labels)
                states = _state_labels(name, system, taken_states)
                lti.append(_Lti(name, system, inputs, outputs, tuple(states)))
            if name in names:
                raise ValueError(f"two blocks are named {name!r}; block names "
                                 "must be unique")
            names.add(name)
            if len(set(inputs)) != len(inputs):
                raise ValueError(f"block {name!r} takes the same signal twice: "
                                 f"{list(inputs)}")
            for signal in outputs:
                if signal in LEADER_SIGNALS:
                    raise ValueError(
                        f"block {name!r} produces {signal!r}, an exogenous input "
                        "(the leader's signals p_lead, v_lead, a_lead)")
                if signal in producers:
                    raise ValueError(
                        f"signal {signal!r} is produced by two blocks, "
                        f"{producers[signal][0]!r} and {name!r}")
                producers[signal] = (name, block)
        consumers = {}
        for block in self.loop_blocks:
            name = block.name
            inputs = ((block.input,) if isinstance(block, (SaturationBlock, DelayBlock))
                      else tuple(block.input_labels))
            for signal in inputs:
                consumers.setdefault(signal, name)
                if signal not in producers and signal not in LEADER_SIGNALS:
                    raise ValueError(
                        f"signal {signal!r}, an input of block {name!r}, is "
                        "produced by no block (and is not one of the leader's "
                        f"signals {', '.join(LEADER_SIGNALS)})")
        if "p" not in producers:
            raise ValueError("the loop must produce the follower's oscillatory "
                             "position 'p' [m]; no block has the output 'p'")
        leaders = tuple(s for s in LEADER_SIGNALS if s in consumers)
        if not leaders:
            raise ValueError("no block takes a leader signal (p_lead, v_lead, "
                             "a_lead): the loop is not driven by its predecessor")
        structure = (tuple(lti), tuple(saturations), tuple(delays), producers,
                     leaders)
        _check_algebraic_loops(structure)
        self._structure_cache = structure
        return structure

    # -- descriptions ----------------------------------------------------------
    @property
    def view(self) -> LoopView:
        """The compiled view (`avsat.loopview.LoopView`), built once."""
        if self._compiled is None:
            from .loopview import LoopView

            self._compiled = LoopView(self)
        return self._compiled

    @property
    def exogenous_inputs(self) -> tuple[str, ...]:
        """The leader signals the loop uses, in the order p_lead, v_lead, a_lead."""
        return self._structure()[4]

    @property
    def signals(self) -> tuple[str, ...]:
        """Every signal the blocks produce, in block order (tuple of str)."""
        return tuple(self._structure()[3])

    @property
    def saturation_blocks(self) -> tuple[SaturationBlock, ...]:
        """The `SaturationBlock` objects, in block order."""
        return self._structure()[1]

    @property
    def delay_blocks(self) -> tuple[DelayBlock, ...]:
        """The `DelayBlock` objects, in block order."""
        return self._structure()[2]

    @property
    def delay(self) -> float:
        """Total of the delays on the loop's blocks [s] (0 without delay).

        With one `DelayBlock` this is its delay; ``actuation_delay`` is an
        alias kept for the seed's model.
        """
        return float(sum(block.seconds for block in self.delay_blocks))

    actuation_delay = delay

    @property
    def saturations(self) -> dict[str, Saturation]:
        """``{name: Saturation}`` of every `SaturationBlock`, in block order."""
        return {block.name: block.saturation for block in self.saturation_blocks}

    @property
    def system_outputs(self) -> tuple[str, ...]:
        """Outputs of the python-control systems: p, v, a first, then the rest."""
        signals = self.signals
        first = [s for s in FOLLOWER_SIGNALS if s in signals]
        return tuple(first + [s for s in signals if s not in first])

    def __repr__(self) -> str:
        kinds = []
        for block in self.loop_blocks:
            kinds.append(block.name)
        return f"SaturatedLoop([{', '.join(kinds)}], name={self._name!r})"

    # -- linear views ----------------------------------------------------------
    def linear_frequency_response(
        self, omega: npt.ArrayLike
    ) -> complex | npt.NDArray[np.complex128]:
        """Exact linear frequency response T(j omega) = P / P_lead, delays included.

        The saturations are replaced by unit gains, the delays by
        ``exp(-j omega d)``, and the leader's signals are those of
        ``p_lead = Im(P_lead exp(j omega t))``: ``V_lead = j omega P_lead``,
        ``A_lead = -omega^2 P_lead``.

        Parameters
        ----------
        omega : float or array_like
            Frequency [rad/s], finite and ``>= 0``.

        Returns
        -------
        complex or ndarray of complex
        """
        w = np.asarray(omega, dtype=float)
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("omega must be finite and >= 0 [rad/s]")
        value = self.view.linear_response(w.ravel()).reshape(w.shape)
        return value[()] if value.ndim == 0 else value

    def _subsystems(self, *, saturated, pade_order):
        lti, saturations, delays, _, _ = self._structure()
        systems = []
        for block in lti:
            sys = block.system
            systems.append(ct.ss(sys.A, sys.B, sys.C, sys.D, inputs=list(block.inputs),
                                 outputs=list(block.outputs), states=list(block.states),
                                 name=block.name))
        for block in saturations:
            if saturated:
                fn = block.saturation
                systems.append(ct.nlsys(
                    None, lambda t, x, u, params, fn=fn: np.array([fn(u[0])]),
                    inputs=[block.input], outputs=[block.output], name=block.name))
            else:
                systems.append(_static_gain(block.input, block.output, block.name))
        for block in delays:
            systems.append(_pade_block(block, pade_order))
        return systems

    def _interconnect(self, *, saturated, pade_order, name):
        if name is not None and not isinstance(name, str):
            raise ValueError(f"name must be a string or None, got {name!r}")
        # the view refuses a neutral delay loop (a cycle of delays through
        # static paths), which Padé blocks would turn into an algebraic loop
        _ = self.view
        systems = self._subsystems(saturated=saturated, pade_order=pade_order)
        states = [label for sys in systems for label in sys.state_labels]
        return ct.interconnect(
            systems, inputs=list(self.exogenous_inputs),
            outputs=list(self.system_outputs), states=states, name=name)

    def nonlinear_system(
        self, *, pade_order: int = 4, name: str | None = None
    ) -> ct.InterconnectedSystem:
        """The saturated loop as a `control.InterconnectedSystem`.

        Built with `control.interconnect` from the loop's own blocks: the LTI
        systems, a static `control.nlsys` per saturation calling its
        `Saturation`, and a Padé block of order `pade_order` per delay
        (a balanced realisation, so that `control.linearize` at its default
        step is accurate). Inputs: `exogenous_inputs`; outputs:
        `system_outputs`.

        Parameters
        ----------
        pade_order : int, optional
            Order of the Padé approximant of each delay (default 4).
        name : str, optional
            System name (default: the loop's name).
        """
        return self._interconnect(saturated=True, pade_order=pade_order,
                                  name=name or self._name)

    def linear_system(
        self, *, pade_order: int = 4, name: str | None = None
    ) -> ct.StateSpace:
        """The same interconnection with unit gains for the saturations.

        Returns
        -------
        control.StateSpace
        """
        return self._interconnect(saturated=False, pade_order=pade_order,
                                  name=name or self._name + "_linear")

    def transfer_function(self, *, pade_order: int = 4) -> ct.TransferFunction:
        """Linear transfer function T(s) from ``p_lead`` to ``p``.

        ``v_lead`` and ``a_lead`` are the derivatives of ``p_lead``, so
        ``T = G_{p, p_lead} + s G_{p, v_lead} + s^2 G_{p, a_lead}``, read off
        `linear_system`; delays are replaced by Padé approximants of
        `pade_order` (use `linear_frequency_response` for the exact delay).

        Returns
        -------
        control.TransferFunction
        """
        lin = self.linear_system(pade_order=pade_order)
        out = lin.output_labels.index("p")
        num = np.zeros(1)
        den = None
        for power, label in enumerate(LEADER_SIGNALS):
            if label not in lin.input_labels:
                continue
            column = lin.input_labels.index(label)
            num_i, den_i = sps.ss2tf(lin.A, lin.B, lin.C[[out]], lin.D[[out]],
                                     input=column)
            den = den_i if den is None else den
            num = np.polyadd(num, np.polymul([1.0] + [0.0] * power, num_i[0]))
        num = np.trim_zeros(np.where(np.abs(num) < 1e-12 * np.abs(num).max(),
                                     0.0, num), "f")
        if num.size == 0:
            num = np.zeros(1)
        return ct.tf(num, den, inputs="p_lead", outputs="p",
                     name=self._name + "_T")


def _portable(block):
    """A picklable stand-in for a python-control LTI block."""
    if isinstance(block, (SaturationBlock, DelayBlock)):
        return block
    system = ct.ss(block) if isinstance(block, ct.TransferFunction) else block
    return ("lti", system.A, system.B, system.C, system.D,
            list(system.input_labels), list(system.output_labels),
            list(system.state_labels), block.name, system.dt)


def _restored(block):
    if isinstance(block, tuple) and block and block[0] == "lti":
        _, A, B, C, D, inputs, outputs, states, name, dt = block
        return ct.ss(A, B, C, D, dt, inputs=inputs, outputs=outputs, states=states,
                     name=name)
    return block


def _static_gain(source, target, name):
    return ct.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[1.0]],
                 inputs=[source], outputs=[target], name=name)


def _pade_block(block, order):
    """A balanced state-space realisation of the Padé approximant of a delay."""
    if isinstance(order, bool) or not (isinstance(order, (int, np.integer))
                                       and order >= 1):
        raise ValueError(f"pade_order must be an integer >= 1, got {order!r}")
    if block.seconds == 0:
        return _static_gain(block.input, block.output, block.name)
    num, den = ct.pade(block.seconds, int(order))
    a, b, c, d = _balanced(*sps.tf2ss(num, den))
    states = [f"{block.name}[{i}]" if block.name != "delay" else f"delay[{i}]"
              for i in range(a.shape[0])]
    return ct.ss(a, b, c, d, inputs=[block.input], outputs=[block.output],
                 states=states, name=block.name)


def _balanced(a, b, c, d):
    """Balanced realisation (equal, diagonal Gramians) of a stable system.

    tf2ss gives the companion form, whose output row grows like
    (order / delay)^order, so `control.linearize` at its default step was off
    by the size of that row. A Padé approximant is all-pass, so its Hankel
    singular values are all 1 and the balanced realisation has entries of
    the size of its poles.
    """
    # A diagonal similarity first (the companion form's scales are far apart),
    # then the square-root balancing on the better conditioned Gramians.
    _, (scale, _) = linalg.matrix_balance(a, permute=False, separate=True)
    a = a * scale[None, :] / scale[:, None]
    b, c = b / scale[:, None], c * scale[None, :]
    try:
        with np.errstate(all="raise"):
            controllability = linalg.solve_continuous_lyapunov(a, -b @ b.T)
            observability = linalg.solve_continuous_lyapunov(a.T, -c.T @ c)
            lc = linalg.cholesky(controllability, lower=True)
            lo = linalg.cholesky(observability, lower=True)
            u, hankel, vt = linalg.svd(lo.T @ lc)
            root = 1 / np.sqrt(hankel)
    except (linalg.LinAlgError, FloatingPointError):
        return a, b, c, d
    forward = lc @ vt.T * root[None, :]
    back = (root[:, None] * u.T) @ lo.T
    return back @ a @ forward, back @ b, c @ forward, d


def _check_algebraic_loops(structure):
    """Refuse a signal that depends on itself through direct feedthrough."""
    lti, saturations, delays, _, _ = structure
    edges = {}
    for block in lti:
        D = np.asarray(block.system.D)
        for i, target in enumerate(block.outputs):
            for j, source in enumerate(block.inputs):
                if D[i, j] != 0:
                    edges.setdefault(source, []).append((block.name, target))
    for block in saturations:
        edges.setdefault(block.input, []).append((block.name, block.output))
    for block in delays:
        if block.seconds == 0:
            edges.setdefault(block.input, []).append((block.name, block.output))
    state = {}

    def visit(signal, path):
        state[signal] = 1
        for name, target in edges.get(signal, ()):
            if state.get(target) == 1:
                start = next(i for i, (s, _) in enumerate(path) if s == target) \
                    if any(s == target for s, _ in path) else 0
                cycle = [*path[start:], (signal, name)]
                text = " -> ".join(f"{s} -> [{b}]" for s, b in cycle) + f" -> {target}"
                raise ValueError(
                    f"algebraic loop through block {name!r} and signal "
                    f"{target!r}: {text}; every loop must pass through an "
                    "integrator, a strictly proper block or a delay")
            if state.get(target) is None:
                visit(target, [*path, (signal, name)])
        state[signal] = 2

    for signal in list(edges):
        if state.get(signal) is None:
            visit(signal, [])
