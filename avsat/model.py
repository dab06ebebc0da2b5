"""The car-following loop of one automated vehicle, defined once.

The loop, in the oscillatory coordinates of the seed's Section 2::

    v       = sat_v(v_tilde)                            velocity_saturation
    a_cmd   = k1 (p_lead - p) + k2 v_lead + k3 v        controller
    a       = sat_a(a_cmd(t - delay))                   [delay], accel_saturation
    dv_tilde/dt = a                                     speed_integrator
    dp/dt       = v                                     position_integrator

with ``k1 = kd``, ``k2 = kv`` and ``k3 = -kv - kd * time_gap`` (seed eq. (new
linear generic control)). ``v_tilde`` keeps integrating while ``v`` is held at
a limit (windup), exactly as in the seed's model.

The controller law is written once, in `CarFollowingModel.controller`; its
gains (`CarFollowingModel.controller_gains`, hence ``k1, k2, k3`` and the
controller block's linear gains) are read off it at unit inputs.

The static blocks live in one table, `CarFollowingModel.blocks`. Every
consumer is built from it: `CarFollowingModel.nonlinear_system` turns each
block into a python-control system and interconnects them by signal name,
`CarFollowingModel.linear_system` does the same with the saturations replaced
by unit gains, `CarFollowingModel.transfer_function` is read off the linear
system, and `CarFollowingModel.evaluate` walks the same table on numpy arrays
for batched simulators. The saturation blocks call the very `Saturation`
objects whose describing functions the harmonic balance uses.

The actuation delay sits between the controller and the acceleration
saturation. A pure delay commutes with a memoryless saturation, so the exact
model does not care; placing the Padé approximant *before* the saturation
keeps the saturated acceleration inside its limits even though a Padé
approximant overshoots.
"""

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy import signal as sps

from .nonlinear import Saturation

__all__ = ["Block", "CarFollowingModel"]

INF = math.inf


@dataclass(frozen=True)
class Block:
    """A memoryless block of the loop: ``output = function(*inputs)``.

    Attributes
    ----------
    name : str
        Block name; also the python-control subsystem name.
    inputs : tuple of str
        Names of the input signals, in argument order.
    output : str
        Name of the output signal.
    function : callable
        Elementwise on numpy arrays (broadcasting), and on floats.
    linear_gain : tuple of float
        Row of gains of the block's linearisation, used by `linear_system`.
    """

    name: str
    inputs: tuple
    output: str
    function: Callable
    linear_gain: tuple


def _positive(name, value, *, strict=True):
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if value < 0 or (strict and value == 0):
        bound = "> 0" if strict else ">= 0"
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    return value


def _limits(name, limits):
    try:
        lower, upper = limits
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a pair (lower, upper), got {limits!r}") from None
    try:
        return Saturation(lower, upper)
    except ValueError as err:
        raise ValueError(f"{name}: {err}") from None


#: Inputs of the controller block, in the argument order of `controller`.
CONTROLLER_INPUTS = ("p_lead", "v_lead", "p", "v")


def _linear_row(function, n_inputs):
    """Gains of a linear function, read off its values at unit inputs.

    Checked at zero and at one generic point, so an affine or nonlinear
    function is refused rather than silently linearised.
    """
    def at(x):
        return float(function(*x))

    gains = tuple(at([1.0 if j == i else 0.0 for j in range(n_inputs)])
                  for i in range(n_inputs))
    probe = [0.5 + 0.75 * i for i in range(n_inputs)]
    expected = sum(g * x for g, x in zip(gains, probe, strict=True))
    scale = sum(abs(g * x) for g, x in zip(gains, probe, strict=True))
    if at([0.0] * n_inputs) != 0.0 or abs(at(probe) - expected) > 1e-12 * scale:
        raise ValueError("controller must be linear in (p_lead, v_lead, p, v)")
    return gains


def _speed_limits(limits):
    try:
        v_min, v_max = limits
        v_min, v_max = float(v_min), float(v_max)
    except (TypeError, ValueError):
        raise ValueError("speed_limits must be a pair of real numbers "
                         f"(v_min, v_max), got {limits!r}") from None
    if math.isnan(v_min) or math.isnan(v_max):
        raise ValueError(f"speed_limits must not be NaN, got {limits!r}")
    if not v_min < v_max:
        raise ValueError(f"speed_limits must have v_min < v_max, got {limits!r}")
    return v_min, v_max


class CarFollowingModel:
    """Linear feedback car-following controller with acceleration and speed limits.

    Parameters
    ----------
    kd : float
        Gain on the spacing deviation [1/s^2], ``kd > 0``.
    kv : float
        Gain on the speed difference [1/s], ``kv > 0``.
    time_gap : float
        Time gap of the spacing policy [s], ``time_gap >= 0`` (0 is the
        constant-distance policy).
    accel_limits : (float, float), optional
        ``(a_min, a_max)`` [m/s^2], with ``a_min < 0 < a_max``; infinite for
        no limit (the default).
    velocity_limits : (float, float), optional
        Limits of the oscillatory speed ``(v~_min, v~_max)`` [m/s], with
        ``v~_min < 0 < v~_max``. See `from_speed_limits` to give absolute
        speed limits and an equilibrium speed instead.
    actuation_delay : float, optional
        Pure delay on the acceleration path [s], ``>= 0``.
    name : str, optional
        Used as the name of the python-control systems.

    Raises
    ------
    ValueError
        For any parameter out of range; the message names the parameter.

    Examples
    --------
    The seed's default controller with its acceleration limits:

    >>> model = CarFollowingModel(1.0, 2.0, 1.0, accel_limits=(-5, 5))
    >>> model.k1, model.k2, model.k3
    (1.0, 2.0, -3.0)
    >>> T = model.transfer_function()
    >>> T.num[0][0], T.den[0][0]
    (array([2., 1.]), array([1., 3., 1.]))
    >>> round(float(abs(model.linear_frequency_response(2 * np.pi * 0.1))), 4)
    0.8112
    """

    def __init__(self, kd, kv, time_gap, *, accel_limits=(-INF, INF),
                 velocity_limits=(-INF, INF), actuation_delay=0.0, name=None):
        self._kd = _positive("kd", kd)
        self._kv = _positive("kv", kv)
        self._time_gap = _positive("time_gap", time_gap, strict=False)
        self._delay = _positive("actuation_delay", actuation_delay, strict=False)
        self._accel_saturation = _limits("accel_limits", accel_limits)
        self._velocity_saturation = _limits("velocity_limits", velocity_limits)
        if name is not None and not isinstance(name, str):
            raise ValueError(f"name must be a string or None, got {name!r}")
        self._name = name or "car_following"

    @classmethod
    def from_speed_limits(cls, kd, kv, time_gap, *, speed_limits,
                          equilibrium_speed, accel_limits=(-INF, INF),
                          actuation_delay=0.0, name=None):
        """Build a model from absolute speed limits and an equilibrium speed.

        The oscillatory speed limits are ``(v_min - v_e, v_max - v_e)``.

        Parameters
        ----------
        speed_limits : (float, float)
            ``(v_min, v_max)`` [m/s], not NaN, ``v_min < v_max``; ``v_min``
            may be ``-inf`` and ``v_max`` may be ``inf``.
        equilibrium_speed : float
            ``v_e`` [m/s], finite and strictly inside ``(v_min, v_max)``.

        Other parameters are those of `CarFollowingModel`.

        Raises
        ------
        ValueError
            Naming `speed_limits` or `equilibrium_speed`, whichever is wrong.

        Examples
        --------
        >>> m = CarFollowingModel.from_speed_limits(
        ...     1, 2, 1, speed_limits=(0, 20), equilibrium_speed=18)
        >>> m.velocity_saturation
        Saturation(lower=-18.0, upper=2.0)
        """
        v_min, v_max = _speed_limits(speed_limits)
        try:
            v_e = float(equilibrium_speed)
        except (TypeError, ValueError):
            raise ValueError("equilibrium_speed must be a real number, "
                             f"got {equilibrium_speed!r}") from None
        if not math.isfinite(v_e):
            raise ValueError(f"equilibrium_speed must be finite, got {v_e!r}")
        if not v_min < v_e < v_max:
            raise ValueError(
                f"equilibrium_speed must lie strictly inside speed_limits "
                f"({v_min}, {v_max}), got {v_e!r}")
        return cls(kd, kv, time_gap, accel_limits=accel_limits,
                   velocity_limits=(v_min - v_e, v_max - v_e),
                   actuation_delay=actuation_delay, name=name)

    def replace(self, **changes):
        """Return a copy with some constructor arguments changed.

        Examples
        --------
        >>> m = CarFollowingModel(1, 2, 1)
        >>> m.replace(accel_limits=(-1, 1)).accel_saturation
        Saturation(lower=-1.0, upper=1.0)
        """
        args = dict(
            kd=self._kd, kv=self._kv, time_gap=self._time_gap,
            accel_limits=(self.accel_saturation.lower, self.accel_saturation.upper),
            velocity_limits=(self.velocity_saturation.lower,
                             self.velocity_saturation.upper),
            actuation_delay=self._delay, name=self._name)
        unknown = set(changes) - set(args)
        if unknown:
            raise TypeError(f"replace() got unexpected keyword(s) {sorted(unknown)}")
        args.update(changes)
        kd, kv, gap = args.pop("kd"), args.pop("kv"), args.pop("time_gap")
        return type(self)(kd, kv, gap, **args)

    # -- parameters -------------------------------------------------------
    kd = property(lambda self: self._kd, doc="Spacing gain kd [1/s^2].")
    kv = property(lambda self: self._kv, doc="Speed-difference gain kv [1/s].")
    time_gap = property(lambda self: self._time_gap, doc="Time gap tau [s].")
    actuation_delay = property(lambda self: self._delay, doc="Delay [s].")
    name = property(lambda self: self._name, doc="System name.")
    accel_saturation = property(
        lambda self: self._accel_saturation,
        doc="`Saturation` on the commanded acceleration [m/s^2].")
    velocity_saturation = property(
        lambda self: self._velocity_saturation,
        doc="`Saturation` on the oscillatory speed [m/s].")

    @property
    def controller_gains(self):
        """Gains of `controller` on ``(p_lead, v_lead, p, v)``, read off it.

        The controller is linear, so its values at the unit input vectors
        are its gains. They feed the python-control controller block
        (`Block.linear_gain`), `k1`, `k2` and `k3`, and through those every
        closed form (transfer function, harmonic balance, stability), so a
        subclass that redefines `controller` changes all of them at once.

        Raises
        ------
        ValueError
            If `controller` is not linear, or does not act on the spacing
            ``p_lead - p`` (gain on ``p`` other than minus that on
            ``p_lead``), which the closed forms assume.

        Examples
        --------
        >>> CarFollowingModel(1, 2, 1).controller_gains
        (1.0, 2.0, -1.0, -3.0)
        """
        cached = self.__dict__.get("_controller_gains")
        if cached is not None:
            return cached
        gains = _linear_row(self.controller, len(CONTROLLER_INPUTS))
        gain_p_lead, _, gain_p, _ = gains
        if gain_p != -gain_p_lead:
            raise ValueError(
                "controller must act on the spacing p_lead - p: its gain on p "
                f"({gain_p!r}) must be minus its gain on p_lead ({gain_p_lead!r})")
        self._controller_gains = gains
        return gains

    @property
    def k1(self):
        """Gain on ``p_lead - p`` [1/s^2]: ``kd`` (read off `controller`)."""
        return self.controller_gains[0]

    @property
    def k2(self):
        """Gain on ``v_lead`` [1/s]: ``kv`` (read off `controller`)."""
        return self.controller_gains[1]

    @property
    def k3(self):
        """Gain on the follower's speed [1/s]: ``-kv - kd * time_gap``."""
        return self.controller_gains[3]

    @property
    def saturations(self):
        """``{'accel': Saturation, 'velocity': Saturation}``."""
        return {"accel": self._accel_saturation,
                "velocity": self._velocity_saturation}

    def __repr__(self):
        parts = [f"kd={self._kd!r}", f"kv={self._kv!r}",
                 f"time_gap={self._time_gap!r}"]
        for label, sat in (("accel_limits", self._accel_saturation),
                           ("velocity_limits", self._velocity_saturation)):
            if sat.is_bounded:
                parts.append(f"{label}=({sat.lower!r}, {sat.upper!r})")
        if self._delay:
            parts.append(f"actuation_delay={self._delay!r}")
        return f"CarFollowingModel({', '.join(parts)})"

    # -- the one definition -----------------------------------------------
    def controller(self, p_lead, v_lead, p, v):
        """Commanded acceleration [m/s^2] (seed eq. (AV model3)); broadcasts.

        ``kd (p_lead - p) + kv v_lead + (-kv - kd time_gap) v``. The only
        place the law is written: `evaluate`, the batched simulators, the
        python-control systems and `controller_gains` (hence `k1`, `k2`,
        `k3` and the closed forms) all take it from here.

        Examples
        --------
        >>> CarFollowingModel(1, 2, 1).controller(5.0, 1.0, 2.0, 1.0)
        2.0
        """
        kd, kv, gap = self._kd, self._kv, self._time_gap
        return kd * (p_lead - p) + kv * v_lead + (-kv - kd * gap) * v

    @property
    def accel_input(self):
        """Signal feeding the acceleration saturation: delayed or not."""
        return "a_cmd_delayed" if self._delay > 0 else "a_cmd"

    @property
    def blocks(self):
        """The static blocks, in evaluation order (tuple of `Block`)."""
        # Built once: the model is immutable, and batched simulators walk
        # this table several times per time step.
        cached = self.__dict__.get("_blocks")
        if cached is not None:
            return cached
        self._blocks = (
            Block("velocity_saturation", ("v_tilde",), "v",
                  self._velocity_saturation, (1.0,)),
            Block("controller", CONTROLLER_INPUTS, "a_cmd", self.controller,
                  self.controller_gains),
            Block("accel_saturation", (self.accel_input,), "a",
                  self._accel_saturation, (1.0,)),
        )
        return self._blocks

    #: Integrators as ``(name, input signal, state/output signal)``.
    integrators = (("speed_integrator", "a", "v_tilde"),
                   ("position_integrator", "v", "p"))

    #: External inputs and the outputs of the python-control systems.
    inputs = ("p_lead", "v_lead")
    outputs = ("p", "v", "a_cmd", "a", "v_tilde")

    def evaluate(self, p_lead, v_lead, v_tilde, p, a_cmd_delayed=None):
        """All loop signals and state derivatives from the block table.

        The numpy counterpart of `nonlinear_system`, for batched simulators:
        every argument may be an array, and they broadcast.

        Parameters
        ----------
        p_lead, v_lead : array_like
            Leader's oscillatory position [m] and speed [m/s].
        v_tilde, p : array_like
            Integrator states: unsaturated oscillatory speed [m/s] and
            oscillatory position [m].
        a_cmd_delayed : array_like, optional
            ``a_cmd(t - actuation_delay)`` [m/s^2]; required when the model
            has a delay (the caller owns the history).

        Returns
        -------
        dict
            Signals ``'v', 'a_cmd', 'a'`` (and the arguments), plus
            ``'d_v_tilde'`` and ``'d_p'``, the integrator derivatives.

        Examples
        --------
        >>> m = CarFollowingModel(1, 2, 1, accel_limits=(-1, 1))
        >>> s = m.evaluate(p_lead=5.0, v_lead=0.0, v_tilde=0.0, p=0.0)
        >>> s['a_cmd'], s['a'], s['d_p']
        (5.0, 1.0, 0.0)
        """
        signals = {"p_lead": p_lead, "v_lead": v_lead, "v_tilde": v_tilde, "p": p}
        if self._delay > 0:
            if a_cmd_delayed is None:
                raise ValueError(
                    "a_cmd_delayed is required for a model with actuation_delay > 0")
            signals["a_cmd_delayed"] = a_cmd_delayed
        calls, derivatives = self._evaluation_plan
        for function, inputs, output in calls:
            if type(inputs) is str:
                signals[output] = function(signals[inputs])
            else:
                signals[output] = function(*inputs(signals))
        for derivative, source in derivatives:
            signals[derivative] = signals[source]
        return signals

    @property
    def _evaluation_plan(self):
        # `blocks` and `integrators` unpacked once: the batched simulators call
        # `evaluate` several times per time step, on small arrays, where the
        # attribute lookups cost as much as the arithmetic. A block's inputs
        # are its one signal's name, or an itemgetter of its signals.
        cached = self.__dict__.get("_plan")
        if cached is None:
            cached = self._plan = (
                tuple((block.function,
                       block.inputs[0] if len(block.inputs) == 1
                       else operator.itemgetter(*block.inputs),
                       block.output)
                      for block in self.blocks),
                tuple(("d_" + state, source) for _, source, state in self.integrators))
        return cached

    # -- python-control systems -------------------------------------------
    def _subsystems(self, *, saturated, pade_order):
        systems = [ct.ss(0.0, 1.0, 1.0, 0.0, inputs=source, outputs=state,
                         states=state, name=name)
                   for name, source, state in self.integrators]
        for block in self.blocks:
            if saturated and isinstance(block.function, Saturation):
                fn = block.function
                systems.append(ct.nlsys(
                    None, lambda t, x, u, params, fn=fn: np.array([fn(u[0])]),
                    inputs=list(block.inputs), outputs=[block.output],
                    name=block.name))
            else:
                systems.append(ct.ss(
                    np.zeros((0, 0)), np.zeros((0, len(block.inputs))),
                    np.zeros((1, 0)), [list(block.linear_gain)],
                    inputs=list(block.inputs), outputs=[block.output],
                    name=block.name))
        if self._delay > 0:
            systems.append(self._pade_block(pade_order))
        return systems

    def _pade_block(self, order):
        if not (isinstance(order, (int, np.integer)) and order >= 1):
            raise ValueError(f"pade_order must be an integer >= 1, got {order!r}")
        num, den = ct.pade(self._delay, int(order))
        delay = ct.ss(ct.tf(num, den))
        n = delay.nstates
        return ct.ss(delay.A, delay.B, delay.C, delay.D, inputs="a_cmd",
                     outputs="a_cmd_delayed",
                     states=[f"delay[{i}]" for i in range(n)], name="delay")

    def _interconnect(self, *, saturated, pade_order, name):
        systems = self._subsystems(saturated=saturated, pade_order=pade_order)
        states = [label for sys in systems for label in sys.state_labels]
        return ct.interconnect(
            systems, inputs=list(self.inputs), outputs=list(self.outputs),
            states=states, name=name)

    def nonlinear_system(self, *, pade_order=4, name=None):
        """The saturated loop as a `control.InterconnectedSystem`.

        Built with `control.interconnect` from the named blocks of
        `blocks` and `integrators` (plus a Padé block ``'delay'`` of order
        `pade_order` when there is an actuation delay). Inputs ``p_lead``
        [m] and ``v_lead`` [m/s]; outputs ``p`` [m], ``v`` (saturated
        oscillatory speed) [m/s], ``a_cmd`` (unsaturated) and ``a``
        (saturated) [m/s^2], and ``v_tilde`` [m/s]. States ``v_tilde``,
        ``p``, then the delay states.

        Examples
        --------
        >>> m = CarFollowingModel(1, 2, 1, accel_limits=(-1, 1))
        >>> sys = m.nonlinear_system()
        >>> sys.state_labels
        ['v_tilde', 'p']
        >>> t = np.linspace(0, 10, 101)
        >>> resp = ct.input_output_response(sys, t, [10 * np.sin(t), 10 * np.cos(t)])
        >>> bool(np.all(np.abs(resp.outputs[3]) <= 1))
        True
        """
        return self._interconnect(saturated=True, pade_order=pade_order,
                                  name=name or self._name)

    def linear_system(self, *, pade_order=4, name=None):
        """The same interconnection without saturations (a `control.StateSpace`).

        Examples
        --------
        >>> CarFollowingModel(1, 2, 1).linear_system().A
        array([[-3., -1.],
               [ 1.,  0.]])
        """
        return self._interconnect(saturated=False, pade_order=pade_order,
                                  name=name or self._name + "_linear")

    def transfer_function(self, *, pade_order=4):
        """Linear transfer function T(s) from ``p_lead`` to ``p``.

        ``v_lead`` is the derivative of ``p_lead``, so
        ``T = G_{p, p_lead} + s G_{p, v_lead}``, read off `linear_system`.
        Without delay this is ``(k2 s + k1) / (s^2 - k3 s + k1)``; with a
        delay the delay is replaced by a Padé approximant of `pade_order`.

        Returns
        -------
        control.TransferFunction
        """
        lin = self.linear_system(pade_order=pade_order)
        out = lin.output_labels.index("p")
        num_p, den = sps.ss2tf(lin.A, lin.B, lin.C[[out]], lin.D[[out]], input=0)
        num_v, _ = sps.ss2tf(lin.A, lin.B, lin.C[[out]], lin.D[[out]], input=1)
        num = np.polyadd(num_p[0], np.polymul([1.0, 0.0], num_v[0]))
        num = np.trim_zeros(np.where(np.abs(num) < 1e-12 * np.abs(num).max(),
                                     0.0, num), "f")
        return ct.tf(num, den, inputs="p_lead", outputs="p",
                     name=self._name + "_T")

    def linear_frequency_response(self, omega):
        """Exact linear frequency response T(j omega), delay included.

        ``T = D (k1 + j w k2) / (-w^2 + D (k1 - j w k3))`` with
        ``D = exp(-j w delay)``.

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
        delay = np.exp(-1j * w * self._delay)
        value = (delay * (self.k1 + 1j * w * self.k2)
                 / (-w**2 + delay * (self.k1 - 1j * w * self.k3)))
        return value[()] if value.ndim == 0 else value
