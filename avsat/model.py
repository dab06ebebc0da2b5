"""The seed's car-following loop as a `SaturatedLoop`, defined once.

`CarFollowingModel` builds the blocks of the seed's loop (seed Section 2)
and, beyond the seed, an actuator lag, CACC feed-forward and a jerk limit;
`avsat.SaturatedLoop` takes any loop composed from python-control LTI
systems, saturations and delays. Every analysis reads the loop through its
compiled view (`avsat.loopview.LoopView`): the linear views, the harmonic
balance, the simulators and the exact orbits take the same matrices and the
very `Saturation` objects of the blocks.

The controller law is written once, in `CarFollowingModel.controller`; its
gains (`CarFollowingModel.controller_gains`, hence ``k1, k2, k3`` and the
controller block) are read off it at unit inputs. ``k1, k2, k3`` remain as
the seed's parameters; no method reads them.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import control as ct
import numpy as np

from .loop import DelayBlock, SaturatedLoop, SaturationBlock
from .nonlinear import Saturation

if TYPE_CHECKING:
    import numpy.typing as npt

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
    inputs: tuple[str, ...]
    output: str
    function: Callable[..., Any]
    linear_gain: tuple[float, ...]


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


def _real(name, value):
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _integrator(source, state, name):
    return ct.ss(0.0, 1.0, 1.0, 0.0, inputs=source, outputs=state, states=state,
                 name=name)


def _gains(inputs, output, gains, name):
    return ct.ss(np.zeros((0, 0)), np.zeros((0, len(inputs))), np.zeros((1, 0)),
                 [list(gains)], inputs=list(inputs), outputs=[output], name=name)


class CarFollowingModel(SaturatedLoop):
    """The seed's car-following loop, with actuator lag, feed-forward and jerk limits.

    A constructor of one `SaturatedLoop`: every method of avsat reads the
    loop through its blocks (`loop_blocks`), and the seed's closed forms
    (``k1``, ``k2``, ``k3``) are kept for reference only. The loop, in the
    oscillatory coordinates of the seed's Section 2::

        v        = sat_v(v_tilde)                           velocity_saturation
        a_cmd    = k1 (p_lead - p) + k2 v_lead + k3 v
                   + kff a_lead                             controller
        a_sat    = sat_a(a_cmd(t - delay))                  [delay], accel_saturation
        a        = a_sat                                    (actuator_lag = 0), or
        da/dt    = sat_j((a_sat - a) / tau_a)               lag_gain, jerk_saturation,
                                                            lag_integrator
        dv_tilde/dt = a                                     speed_integrator
        dp/dt       = v                                     position_integrator

    with ``k1 = kd``, ``k2 = kv`` and ``k3 = -kv - kd * time_gap`` (seed eq.
    (new linear generic control)). ``v_tilde`` keeps integrating while ``v``
    is held at a limit (windup), as in the seed's model; ``a`` is the
    realised acceleration, the rate of ``v_tilde``.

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
    actuator_lag : float, optional
        Time constant tau_a of a first-order lag from the saturated command
        to the realised acceleration [s], ``>= 0`` (0: no lag, the seed's
        loop).
    feedforward_gain : float, optional
        Gain kff on the predecessor's acceleration ``a_lead`` [-], added to
        the command (CACC feed-forward); finite, 0 by default.
    jerk_limits : (float, float), optional
        ``(j_min, j_max)`` [m/s^3]: a saturation on the lag's rate,
        ``a' = sat_j((a_sat - a) / tau_a)``; needs ``actuator_lag > 0``.
    name : str, optional
        Used as the name of the python-control systems.

    Raises
    ------
    ValueError
        For any parameter out of range; the message names the parameter.

    Notes
    -----
    The controller law is written once, in `controller`; its gains
    (`controller_gains`, hence ``k1, k2, k3`` and the controller block) are
    read off it at unit inputs. The actuation delay sits between the
    controller and the acceleration saturation: a pure delay commutes with a
    memoryless saturation, so the exact model does not care, and placing the
    Padé approximant *before* the saturation keeps the saturated acceleration
    inside its limits although a Padé approximant overshoots.

    Examples
    --------
    The seed's default controller with its acceleration limits:

    >>> import numpy as np
    >>> from avsat import CarFollowingModel
    >>> model = CarFollowingModel(1.0, 2.0, 1.0, accel_limits=(-5, 5))
    >>> model.k1, model.k2, model.k3
    (1.0, 2.0, -3.0)
    >>> T = model.transfer_function()
    >>> T.num[0][0], T.den[0][0]
    (array([2., 1.]), array([1., 3., 1.]))
    >>> round(float(abs(model.linear_frequency_response(2 * np.pi * 0.1))), 4)
    0.8112

    With a 0.5 s actuator lag the same controller is linearly string
    unstable at 0.32 Hz (``T = (k2 s + k1) / (tau_a s^3 + s^2 - k3 s + k1)``):

    >>> lagged = model.replace(actuator_lag=0.5)
    >>> lagged.view.state_labels
    ('v_tilde', 'p', 'a')
    >>> round(float(abs(lagged.linear_frequency_response(2 * np.pi * 0.32))), 4)
    1.1436
    """

    #: Roles of the saturations, by block name (`avsat.loopview.LoopView.roles`).
    saturation_roles = types.MappingProxyType({"accel": "accel_saturation",
                                               "velocity": "velocity_saturation",
                                               "jerk": "jerk_saturation"})

    def __init__(
        self,
        kd: float,
        kv: float,
        time_gap: float,
        *,
        accel_limits: tuple[float, float] = (-INF, INF),
        velocity_limits: tuple[float, float] = (-INF, INF),
        actuation_delay: float = 0.0,
        actuator_lag: float = 0.0,
        feedforward_gain: float = 0.0,
        jerk_limits: tuple[float, float] = (-INF, INF),
        name: str | None = None,
    ) -> None:
        self._kd = _positive("kd", kd)
        self._kv = _positive("kv", kv)
        self._time_gap = _positive("time_gap", time_gap, strict=False)
        self._delay = _positive("actuation_delay", actuation_delay, strict=False)
        self._lag = _positive("actuator_lag", actuator_lag, strict=False)
        self._feedforward = _real("feedforward_gain", feedforward_gain)
        self._accel_saturation = _limits("accel_limits", accel_limits)
        self._velocity_saturation = _limits("velocity_limits", velocity_limits)
        self._jerk_saturation = _limits("jerk_limits", jerk_limits)
        if self._jerk_saturation.is_bounded and self._lag == 0:
            raise ValueError("jerk_limits need actuator_lag > 0: the jerk is the "
                             "rate of the lag's state a' = (a_sat - a) / tau_a")
        if name is not None and not isinstance(name, str):
            raise ValueError(f"name must be a string or None, got {name!r}")
        self._name = name or "car_following"
        # The blocks are built at first use, from `controller`, so that a
        # subclass's law is read when it is needed (and refused there).
        self._compiled = None

    @classmethod
    def from_speed_limits(
        cls,
        kd: float,
        kv: float,
        time_gap: float,
        *,
        speed_limits: tuple[float, float],
        equilibrium_speed: float,
        **options: Any,
    ) -> CarFollowingModel:
        """Build a model from absolute speed limits and an equilibrium speed.

        The oscillatory speed limits are ``(v_min - v_e, v_max - v_e)``.

        Parameters
        ----------
        kd, kv, time_gap : float
            As for `CarFollowingModel`.
        speed_limits : (float, float)
            ``(v_min, v_max)`` [m/s], not NaN, ``v_min < v_max``; ``v_min``
            may be ``-inf`` and ``v_max`` may be ``inf``.
        equilibrium_speed : float
            ``v_e`` [m/s], finite and strictly inside ``(v_min, v_max)``.
        **options
            The other keywords of `CarFollowingModel` (``accel_limits``,
            ``actuation_delay``, ``actuator_lag``, ``feedforward_gain``,
            ``jerk_limits``, ``name``).

        Raises
        ------
        ValueError
            Naming `speed_limits` or `equilibrium_speed`, whichever is wrong.

        Examples
        --------
        >>> from avsat import CarFollowingModel
        >>> m = CarFollowingModel.from_speed_limits(
        ...     1, 2, 1, speed_limits=(0, 20), equilibrium_speed=18)
        >>> m.velocity_saturation
        Saturation(lower=-18.0, upper=2.0)
        """
        if "velocity_limits" in options:
            raise TypeError("from_speed_limits() takes speed_limits, not "
                            "velocity_limits")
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
        return cls(kd, kv, time_gap, velocity_limits=(v_min - v_e, v_max - v_e),
                   **options)

    def _arguments(self):
        def pair(sat):
            return (sat.lower, sat.upper)

        return dict(
            kd=self._kd, kv=self._kv, time_gap=self._time_gap,
            accel_limits=pair(self._accel_saturation),
            velocity_limits=pair(self._velocity_saturation),
            actuation_delay=self._delay, actuator_lag=self._lag,
            feedforward_gain=self._feedforward,
            jerk_limits=pair(self._jerk_saturation), name=self._name)

    def replace(self, **changes: Any) -> CarFollowingModel:
        """Return a copy with some constructor arguments changed.

        Examples
        --------
        >>> from avsat import CarFollowingModel
        >>> m = CarFollowingModel(1, 2, 1)
        >>> m.replace(accel_limits=(-1, 1)).accel_saturation
        Saturation(lower=-1.0, upper=1.0)
        """
        args = self._arguments()
        unknown = set(changes) - set(args)
        if unknown:
            raise TypeError(f"replace() got unexpected keyword(s) {sorted(unknown)}")
        args.update(changes)
        kd, kv, gap = args.pop("kd"), args.pop("kv"), args.pop("time_gap")
        return type(self)(kd, kv, gap, **args)

    # -- parameters -------------------------------------------------------
    # (def properties rather than property(lambda ...), so they carry hints)
    @property
    def kd(self) -> float:
        """Spacing gain kd [1/s^2]."""
        return self._kd

    @property
    def kv(self) -> float:
        """Speed-difference gain kv [1/s]."""
        return self._kv

    @property
    def time_gap(self) -> float:
        """Time gap tau [s]."""
        return self._time_gap

    @property
    def actuation_delay(self) -> float:
        """Delay [s]."""
        return self._delay

    delay = actuation_delay

    @property
    def actuator_lag(self) -> float:
        """Actuator lag tau_a [s] (0: none)."""
        return self._lag

    @property
    def feedforward_gain(self) -> float:
        """Feed-forward gain kff on a_lead [-]."""
        return self._feedforward

    @property
    def accel_saturation(self) -> Saturation:
        """`Saturation` on the commanded acceleration [m/s^2]."""
        return self._accel_saturation

    @property
    def velocity_saturation(self) -> Saturation:
        """`Saturation` on the oscillatory speed [m/s]."""
        return self._velocity_saturation

    @property
    def jerk_saturation(self) -> Saturation:
        """`Saturation` on the lag's rate, the jerk [m/s^3]."""
        return self._jerk_saturation

    @property
    def controller_gains(self) -> tuple[float, ...]:
        """Gains of `controller` on ``(p_lead, v_lead, p, v)``, read off it.

        The controller is linear, so its values at the unit input vectors
        are its gains. They feed the python-control controller block, and
        `k1`, `k2` and `k3`, so a subclass that redefines `controller`
        changes every view at once. The feed-forward gain on ``a_lead`` is
        `feedforward_gain`.

        Raises
        ------
        ValueError
            If `controller` is not linear, or does not act on the spacing
            ``p_lead - p`` (gain on ``p`` other than minus that on
            ``p_lead``).

        Examples
        --------
        >>> from avsat import CarFollowingModel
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
    def k1(self) -> float:
        """Gain on ``p_lead - p`` [1/s^2]: ``kd`` (read off `controller`)."""
        return self.controller_gains[0]

    @property
    def k2(self) -> float:
        """Gain on ``v_lead`` [1/s]: ``kv`` (read off `controller`)."""
        return self.controller_gains[1]

    @property
    def k3(self) -> float:
        """Gain on the follower's speed [1/s]: ``-kv - kd * time_gap``."""
        return self.controller_gains[3]

    def __repr__(self) -> str:
        parts = [f"kd={self._kd!r}", f"kv={self._kv!r}",
                 f"time_gap={self._time_gap!r}"]
        for label, sat in (("accel_limits", self._accel_saturation),
                           ("velocity_limits", self._velocity_saturation),
                           ("jerk_limits", self._jerk_saturation)):
            if sat.is_bounded:
                parts.append(f"{label}=({sat.lower!r}, {sat.upper!r})")
        for label, value in (("actuation_delay", self._delay),
                             ("actuator_lag", self._lag),
                             ("feedforward_gain", self._feedforward)):
            if value:
                parts.append(f"{label}={value!r}")
        return f"CarFollowingModel({', '.join(parts)})"

    # -- the one definition -----------------------------------------------
    def controller(
        self,
        p_lead: float | npt.NDArray[np.float64],
        v_lead: float | npt.NDArray[np.float64],
        p: float | npt.NDArray[np.float64],
        v: float | npt.NDArray[np.float64],
    ) -> float | npt.NDArray[np.float64]:
        """Commanded acceleration [m/s^2] (seed eq. (AV model3)); broadcasts.

        ``kd (p_lead - p) + kv v_lead + (-kv - kd time_gap) v``, without the
        feed-forward term ``kff a_lead`` (`feedforward_gain`). The only place
        the law is written: the controller block of `loop_blocks` and
        `controller_gains` (hence `k1`, `k2`, `k3`) take it from here.

        Examples
        --------
        >>> from avsat import CarFollowingModel
        >>> CarFollowingModel(1, 2, 1).controller(5.0, 1.0, 2.0, 1.0)
        2.0
        """
        kd, kv, gap = self._kd, self._kv, self._time_gap
        return kd * (p_lead - p) + kv * v_lead + (-kv - kd * gap) * v

    @property
    def accel_input(self) -> str:
        """Signal feeding the acceleration saturation: delayed or not."""
        return "a_cmd_delayed" if self._delay > 0 else "a_cmd"

    @property
    def accel_output(self) -> str:
        """Output of the acceleration saturation: ``'a'``, or ``'a_sat'`` with a lag."""
        return "a_sat" if self._lag > 0 else "a"

    @property
    def controller_inputs(self) -> tuple[str, ...]:
        """Inputs of the controller block (``a_lead`` with feed-forward)."""
        return CONTROLLER_INPUTS + (("a_lead",) if self._feedforward else ())

    def _build_loop_blocks(self) -> list[ct.LTI | SaturationBlock | DelayBlock]:
        gains = self.controller_gains
        if self._feedforward:
            gains = (*gains, self._feedforward)
        blocks = [
            _integrator("a", "v_tilde", "speed_integrator"),
            _integrator("v", "p", "position_integrator"),
            _gains(self.controller_inputs, "a_cmd", gains, "controller"),
            SaturationBlock(self._velocity_saturation, "v_tilde", "v",
                            name="velocity_saturation"),
        ]
        if self._delay > 0:
            blocks.append(DelayBlock(self._delay, "a_cmd", "a_cmd_delayed",
                                     name="delay"))
        blocks.append(SaturationBlock(self._accel_saturation, self.accel_input,
                                      self.accel_output, name="accel_saturation"))
        if self._lag > 0:
            blocks += [
                _gains(("a_sat", "a"), "j_cmd", (1 / self._lag, -1 / self._lag),
                       "lag_gain"),
                SaturationBlock(self._jerk_saturation, "j_cmd", "j",
                                name="jerk_saturation"),
                _integrator("j", "a", "lag_integrator"),
            ]
        return blocks

    @property
    def blocks(self) -> tuple[Block, ...]:  # type: ignore[override]
        """The memoryless blocks of the seed's loop, in evaluation order.

        A description of the loop's static part as `Block` records (name,
        inputs, output, elementwise function, linear gains); the loop itself
        is `loop_blocks`.
        """
        cached = self.__dict__.get("_blocks")
        if cached is not None:
            return cached
        controller = self.controller
        if self._feedforward:
            kff = self._feedforward

            def controller(p_lead, v_lead, p, v, a_lead, law=self.controller):
                return law(p_lead, v_lead, p, v) + kff * a_lead

        gains = self.controller_gains + ((self._feedforward,)
                                         if self._feedforward else ())
        table = [
            Block("velocity_saturation", ("v_tilde",), "v",
                  self._velocity_saturation, (1.0,)),
            Block("controller", self.controller_inputs, "a_cmd", controller, gains),
            Block("accel_saturation", (self.accel_input,), self.accel_output,
                  self._accel_saturation, (1.0,)),
        ]
        if self._lag > 0:
            lag = self._lag
            table += [
                Block("lag_gain", ("a_sat", "a"), "j_cmd",
                      lambda a_sat, a: (a_sat - a) / lag, (1 / lag, -1 / lag)),
                Block("jerk_saturation", ("j_cmd",), "j", self._jerk_saturation,
                      (1.0,)),
            ]
        self._blocks = tuple(table)
        return self._blocks

    @property
    def integrators(self) -> tuple[tuple[str, str, str], ...]:
        """Integrators as ``(name, input signal, state/output signal)``."""
        out = (("speed_integrator", "a", "v_tilde"),
               ("position_integrator", "v", "p"))
        if self._lag > 0:
            out += (("lag_integrator", "j", "a"),)
        return out

    @property
    def inputs(self) -> tuple[str, ...]:
        """External inputs of the python-control systems."""
        return ("p_lead", "v_lead") + (("a_lead",) if self._feedforward else ())

    @property
    def exogenous_inputs(self) -> tuple[str, ...]:
        return self.inputs

    @property
    def outputs(self) -> tuple[str, ...]:
        """Outputs of the python-control systems."""
        extra = ("a_sat", "j_cmd", "j") if self._lag > 0 else ()
        return ("p", "v", "a_cmd", "a", "v_tilde", *extra)

    system_outputs = outputs

    def evaluate(
        self,
        p_lead: npt.ArrayLike,
        v_lead: npt.ArrayLike,
        v_tilde: npt.ArrayLike,
        p: npt.ArrayLike,
        a_cmd_delayed: npt.ArrayLike | None = None,
        *,
        a: npt.ArrayLike | None = None,
        a_lead: npt.ArrayLike | None = None,
    ) -> dict[str, Any]:
        """All loop signals and state derivatives (numpy, broadcasting).

        The numpy counterpart of `nonlinear_system`, from the same compiled
        view (`view`) as the fast simulator and the exact orbits.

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
        a : array_like, optional
            The lag's state, the realised acceleration [m/s^2]; required
            when ``actuator_lag > 0``.
        a_lead : array_like, optional
            Leader's acceleration [m/s^2]; 0 by default.

        Returns
        -------
        dict
            Every signal of the loop (``'v', 'a_cmd', 'a'``, ...), the
            arguments, and ``'d_v_tilde'``, ``'d_p'`` (and ``'d_a'``), the
            integrator derivatives.

        Examples
        --------
        >>> from avsat import CarFollowingModel
        >>> m = CarFollowingModel(1, 2, 1, accel_limits=(-1, 1))
        >>> s = m.evaluate(p_lead=5.0, v_lead=0.0, v_tilde=0.0, p=0.0)
        >>> s['a_cmd'], s['a'], s['d_p']
        (5.0, 1.0, 0.0)
        """
        if self._delay > 0 and a_cmd_delayed is None:
            raise ValueError(
                "a_cmd_delayed is required for a model with actuation_delay > 0")
        if self._lag > 0 and a is None:
            raise ValueError("a (the lag's state) is required for a model with "
                             "actuator_lag > 0")
        view = self.view
        states = {"v_tilde": v_tilde, "p": p, "a": a}
        arrays = np.broadcast_arrays(
            *(np.asarray(states[label], dtype=float) for label in view.state_labels),
            np.asarray(p_lead, dtype=float), np.asarray(v_lead, dtype=float),
            np.asarray(0.0 if a_lead is None else a_lead, dtype=float),
            *(() if a_cmd_delayed is None else (np.asarray(a_cmd_delayed, float),)))
        n = view.n_states
        x = np.stack(arrays[:n])
        leader = np.stack(arrays[n:n + 3])
        delayed = np.stack(arrays[n + 3:]) if view.q else None
        names = [s for s in self.signals if s not in view.state_labels]
        out = view.evaluate(x, leader, delayed, signals=names)
        given = dict(states, p_lead=p_lead, v_lead=v_lead, a_lead=a_lead)

        def own(label, array):
            # the caller's array where it has the full shape (as the block
            # walk did), else a writeable copy of the broadcast view
            value = given[label]
            if isinstance(value, np.ndarray) and value.shape == array.shape:
                return value
            return np.array(array)

        signals = {"p_lead": own("p_lead", arrays[n]),
                   "v_lead": own("v_lead", arrays[n + 1])}
        if a_lead is not None or self._feedforward:
            signals["a_lead"] = own("a_lead", arrays[n + 2])
        for i, label in enumerate(view.state_labels):
            signals[label] = own(label, arrays[i])
        for name in names:
            signals[name] = out[name]
        for i, label in enumerate(view.state_labels):
            signals["d_" + label] = out["dx"][i]
        if np.ndim(signals["p"]) == 0:
            signals = {key: float(value) for key, value in signals.items()}
        return signals
