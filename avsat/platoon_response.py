"""Results of a platoon analysis: amplitude profiles, branches, verdicts, plots.

A `PlatoonResponse` holds, for one leader ``p_lead = R sin(omega t)`` per
frequency, every vehicle's oscillation: arrays shaped (n_vehicles, n_omega),
row k-1 for vehicle k (vehicle 1 is the first follower).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from control import ControlPlot

from .response import _STYLES, _Verdict

if TYPE_CHECKING:
    from collections.abc import Sequence

    import numpy.typing as npt
    from matplotlib.axes import Axes

    from .balance import OscillationCandidate
    from .platoon import Platoon

__all__ = ["PlatoonBranch", "PlatoonResponse", "PlatoonStringStability", "profile_plot",
           "profile_table"]


@dataclass(frozen=True, eq=False)
class PlatoonBranch:
    """One branch of the describing-function cascade at one frequency.

    Attributes
    ----------
    choice : tuple of int
        At each vehicle reached, which of its stable candidates the branch
        takes (0 is the one of least amplitude). The *primary* branch takes
        0 everywhere.
    amplitude : ndarray, shape (n_vehicles,)
        First-harmonic oscillation amplitude of each vehicle's position [m];
        NaN past `end`.
    response : ndarray of complex, shape (n_vehicles,)
        ``p_k / p_lead``: the product of the `vehicle_response` up to k.
    vehicle_response : ndarray of complex, shape (n_vehicles,)
        ``F_k = p_k / p_{k-1}``, each vehicle against its own leader.
    accel_amplitude, velocity_amplitude : ndarray, shape (n_vehicles,)
        B_a [m/s^2] and B_v [m/s] at the inputs of each vehicle's saturations
        of role 'accel' and 'velocity' (`avsat.loopview.LoopView.roles`);
        NaN where a vehicle's loop has no such role.
    saturated : ndarray of bool, shape (n_vehicles,)
        Where a limit is reached.
    candidates : tuple
        Each vehicle's `OscillationCandidate` (None for methods without
        candidates, and past `end`).
    end : int or None
        The vehicle (1-based) at which the branch has no stable solution;
        None if it reaches the end of the string.
    reason : str or None
        ``'no_stable'`` or ``'unbounded'`` when `end` is set.
    """

    choice: tuple[int, ...]
    amplitude: npt.NDArray[np.float64]
    response: npt.NDArray[np.complex128]
    vehicle_response: npt.NDArray[np.complex128]
    accel_amplitude: npt.NDArray[np.float64]
    velocity_amplitude: npt.NDArray[np.float64]
    saturated: npt.NDArray[np.bool_]
    candidates: tuple[OscillationCandidate | None, ...]
    end: int | None = None
    reason: str | None = None

    @property
    def primary(self) -> bool:
        """True for the branch of least-amplitude candidates."""
        return not any(self.choice)

    def __repr__(self) -> str:
        last = self.amplitude[-1]
        tail = (f"ends at vehicle {self.end} ({self.reason})" if self.end
                else f"last amplitude {last:.4g} m")
        return f"<PlatoonBranch choice={self.choice}, {tail}>"


@dataclass(frozen=True)
class PlatoonStringStability(_Verdict):
    """String-stability verdict of a platoon: no vehicle amplifies, ``|F_k| <= 1``.

    Attributes
    ----------
    stable : bool
        ``max |F_k| <= 1 + tolerance`` over vehicles, frequencies (and, for
        the cascade, every branch).
    max_amplification : float
        The largest ``|F_k| = |p_k| / |p_{k-1}|`` [-].
    worst_vehicle : int
        The vehicle (1-based) where it occurs.
    worst_omega : float
        The frequency [rad/s].
    leader_amplitude : float
        The leader amplitude R [m] at that frequency.
    method : str
    branch : tuple or None
        The cascade branch's `PlatoonBranch.choice` (None for simulation
        and where the cascade has a single branch everywhere).
    tolerance : float
    undefined : int
        Vehicle-frequency pairs without a value (NaN), left out.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat import Platoon
    >>> from avsat.scenarios import misjudged_model
    >>> w = 2 * np.pi * np.linspace(0.05, 0.3, 26)
    >>> profile = Platoon([misjudged_model()] * 3).amplitude_profile(
    ...     w, 0.2, method='linear')
    >>> profile.string_stability()  # doctest: +ELLIPSIS
    <PlatoonStringStability 'linear': string UNSTABLE, max |F_k| = 1.435 at vehicle 1,
     0.13 Hz...>
    """

    stable: bool
    max_amplification: float
    worst_vehicle: int
    worst_omega: float
    leader_amplitude: float
    method: str
    branch: tuple[int, ...] | None
    tolerance: float
    undefined: int

    def __repr__(self) -> str:
        verdict = "string stable" if self.stable else "string UNSTABLE"
        where = f"vehicle {self.worst_vehicle}, {self.worst_frequency_hz:.4g} Hz"
        branch = "" if self.branch is None else f", branch {self.branch}"
        note = (f"; {self.undefined} value(s) undefined, left out"
                if self.undefined else "")
        return (f"<PlatoonStringStability {self.method!r}: {verdict}, max |F_k| = "
                f"{self.max_amplification:.4g} at {where} (R = "
                f"{self.leader_amplitude:.4g} m){branch}{note}>")


class PlatoonResponse:
    """Every vehicle's steady oscillation, per leader frequency.

    Built by `Platoon.amplitude_profile`; arrays are shaped
    (n_vehicles, n_omega), row k-1 for vehicle k.

    Attributes
    ----------
    platoon : Platoon
    omega : ndarray
        Leader frequencies [rad/s].
    leader_amplitude : ndarray
        Leader amplitude R [m] per frequency.
    method : str
        ``'linear'``, ``'idf'``, ..., or ``'simulation'``.
    label : str
        Legend label.
    amplitude : ndarray
        First-harmonic amplitude of each vehicle's position [m].
    response : ndarray of complex
        ``p_k / p_lead``.
    vehicle_response : ndarray of complex
        ``F_k = p_k / p_{k-1}``.
    accel_amplitude : ndarray
        First-harmonic amplitude of each vehicle's commanded acceleration
        [m/s^2]: the input of its saturation of role 'accel' (``a_cmd`` for
        `CarFollowingModel`; in simulation before any delay, else the signal
        ``a_cmd``); NaN where a vehicle has neither.
    branches : list or None
        Cascade: per frequency, the list of its `PlatoonBranch` (primary
        first).
    n_branches : ndarray of int
        Cascade: distinct stable solutions reaching each vehicle.
    multivalued : ndarray of bool
        ``n_branches > 1``.
    converged : ndarray of bool or None
        Simulation: the vehicle reached a periodic steady state.
    extra : tuple of str
        Names of further per-point arrays (e.g. ``saturated``,
        ``no_stable``, ``kind``, ``periods``).
    """

    def __init__(
        self,
        platoon: Platoon,
        omega: npt.ArrayLike,
        leader_amplitude: npt.ArrayLike,
        method: str,
        *,
        amplitude: npt.ArrayLike,
        response: npt.ArrayLike,
        vehicle_response: npt.ArrayLike,
        accel_amplitude: npt.ArrayLike,
        label: str | None = None,
        branches: list[list[PlatoonBranch]] | None = None,
        n_branches: npt.ArrayLike | None = None,
        converged: npt.ArrayLike | None = None,
        **extra: Any,
    ) -> None:
        self.platoon = platoon
        self.omega = np.asarray(omega, dtype=float)
        self.leader_amplitude = np.asarray(leader_amplitude, dtype=float)
        self.method = str(method)
        self.label = label or self.method
        shape = (platoon.n_vehicles, self.omega.size)
        self.amplitude = np.asarray(amplitude, dtype=float).reshape(shape)
        self.response = np.asarray(response, dtype=complex).reshape(shape)
        self.vehicle_response = np.asarray(vehicle_response,
                                           dtype=complex).reshape(shape)
        self.accel_amplitude = np.asarray(accel_amplitude, dtype=float).reshape(shape)
        self.branches = branches
        self.n_branches = (np.ones(shape, dtype=int) if n_branches is None
                           else np.asarray(n_branches, dtype=int).reshape(shape))
        self.multivalued = self.n_branches > 1
        self.converged = (None if converged is None
                          else np.asarray(converged, dtype=bool).reshape(shape))
        self.extra = tuple(sorted(extra))
        for key, value in extra.items():
            setattr(self, key, value)

    @classmethod
    def from_branches(
        cls,
        platoon: Platoon,
        omega: npt.ArrayLike,
        leader: npt.ArrayLike,
        method: str,
        points: Sequence[tuple[list[PlatoonBranch], bool]],
    ) -> PlatoonResponse:
        """Assemble the cascade's per-point ``(branches, truncated)`` results."""
        branches = [found for found, _ in points]
        primary = [found[0] for found in branches]

        def stack(name):
            return np.stack([getattr(b, name) for b in primary], axis=1)

        n_vehicles = platoon.n_vehicles
        counts = np.zeros((n_vehicles, len(points)), dtype=int)
        no_stable = np.zeros(counts.shape, dtype=bool)
        unbounded = np.zeros(counts.shape, dtype=bool)
        for i, found in enumerate(branches):
            for k in range(n_vehicles):
                counts[k, i] = len({b.choice[:k + 1] for b in found
                                    if len(b.choice) > k})
            if primary[i].end is not None:
                flags = no_stable if primary[i].reason == "no_stable" else unbounded
                flags[primary[i].end - 1, i] = True
        label = "DF approx. (our reading)" if method == "df_approx" else None
        return cls(platoon, omega, leader, method, amplitude=stack("amplitude"),
                   response=stack("response"),
                   vehicle_response=stack("vehicle_response"),
                   accel_amplitude=stack("accel_amplitude"), label=label,
                   branches=branches, n_branches=counts,
                   velocity_amplitude=stack("velocity_amplitude"),
                   saturated=stack("saturated"), no_stable=no_stable,
                   unbounded=unbounded,
                   truncated=np.array([t for _, t in points], dtype=bool))

    @property
    def n_vehicles(self) -> int:
        """Number of followers."""
        return self.amplitude.shape[0]

    @property
    def frequency_hz(self) -> npt.NDArray[np.float64]:
        """Frequencies [Hz]."""
        return self.omega / (2 * np.pi)

    @property
    def amplification(self) -> npt.NDArray[np.float64]:
        """``|F_k|``: each vehicle's amplitude over its leader's [-]."""
        return np.abs(self.vehicle_response)

    @property
    def gain(self) -> npt.NDArray[np.float64]:
        """``|p_k / p_lead|``: amplitude over the platoon leader's [-]."""
        return np.abs(self.response)

    def __repr__(self) -> str:
        return (f"<PlatoonResponse method={self.method!r}, {self.n_vehicles} "
                f"vehicles, {self.omega.size} frequencies>")

    def string_stability(self, *, tolerance: float = 1e-9) -> PlatoonStringStability:
        """Verdict ``|F_k| <= 1`` for every vehicle and frequency.

        For the cascade every branch counts: a string is called stable only
        if no steady state that the DF predicts amplifies.

        Returns
        -------
        PlatoonStringStability

        Raises
        ------
        ValueError
            If there is no finite value at all.
        """
        from .response import _check_tolerance

        tol = _check_tolerance(tolerance)
        candidates: list[
            tuple[npt.NDArray[np.float64], tuple[int, tuple[int, ...]] | None]
        ] = [(self.amplification, None)]
        if self.branches is not None:
            for i, found in enumerate(self.branches):
                for branch in found[1:]:
                    column = np.full(self.amplification.shape, np.nan)
                    column[:, i] = np.abs(branch.vehicle_response)
                    candidates.append((column, (i, branch.choice)))
        finite = np.isfinite(self.amplification)
        if not finite.any() and len(candidates) == 1:
            raise ValueError("the response has no finite value")
        best, where, branch = -np.inf, None, None
        for values, tag in candidates:
            masked = np.where(np.isfinite(values), values, -np.inf)
            index = np.unravel_index(np.argmax(masked), masked.shape)
            if masked[index] > best:
                best, where = float(masked[index]), index
                branch = None if tag is None else tag[1]
        if where is None or not np.isfinite(best):
            raise ValueError("the response has no finite value")
        if branch is None and self.branches is not None:
            branch = self.branches[where[1]][0].choice
        return PlatoonStringStability(
            stable=best <= 1 + tol, max_amplification=best,
            worst_vehicle=int(where[0]) + 1, worst_omega=float(self.omega[where[1]]),
            leader_amplitude=float(self.leader_amplitude[where[1]]),
            method=self.method,
            branch=branch if self.branches is not None and self.multivalued.any()
            else None,
            tolerance=tol, undefined=int((~finite).sum()))

    def plot(self, *others: PlatoonResponse, **kwargs: Any) -> ControlPlot:
        """Overlay this profile and `others`; see `profile_plot`."""
        return profile_plot([self, *others], **kwargs)


_MARKERS = ("o", "s", "^", "D", "v")


def _style(method):
    style = dict(_STYLES.get(method, {}))
    if method == "simulation":
        style.update(markersize=5)
    return style


def profile_plot(
    profiles: PlatoonResponse | Sequence[PlatoonResponse],
    *,
    vehicles: Sequence[int] | None = None,
    frequencies: Sequence[float] | None = None,
    hz: bool = True,
    axes: Sequence[Axes] | npt.NDArray[np.object_] | None = None,
    title: str | None = None,
    log: bool = True,
    branches: bool = True,
) -> ControlPlot:
    """Amplitude along the string and against frequency, for several methods.

    Top: the amplitude [m] of the chosen `vehicles` against frequency, with
    the leader's amplitude in grey. Bottom: the amplitude profile along the
    string (vehicle 0 is the leader) at the chosen `frequencies`.

    Parameters
    ----------
    profiles : PlatoonResponse or list of them
        Typically the same platoon by ``'linear'``, ``'idf'`` and
        ``'simulation'``; each gets the style of its method.
    vehicles : sequence of int, optional
        Vehicles (1-based) of the top panel; default the last one.
    frequencies : sequence of float, optional
        Frequencies of the bottom panel, in Hz if `hz` else rad/s (the
        nearest grid point of each profile is drawn). Default: where the
        first profile amplifies most.
    hz : bool, optional
        Frequencies in Hz (default) or rad/s.
    axes : array of 2 matplotlib Axes, optional
    title : str, optional
    log : bool, optional
        Logarithmic amplitude axes (default), to show linear growth; the
        bottom axis only when its values span more than a factor of 20.
    branches : bool, optional
        Cascade profiles: draw the other stable branches' amplitudes of the
        top panel's vehicles as hollow markers.

    Returns
    -------
    control.ControlPlot
        ``lines`` shaped (2, 1) (lists of Line2D), ``axes`` (2, 1).

    Notes
    -----
    Frequencies where a simulated vehicle did not converge, or where the
    cascade has no stable solution, have no value and are marked with grey
    crosses along the bottom of the top panel.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat import Platoon
    >>> from avsat.scenarios import misjudged_model
    >>> platoon = Platoon([misjudged_model()] * 4)
    >>> w = 2 * np.pi * np.linspace(0.05, 0.3, 11)
    >>> cplt = profile_plot([platoon.amplitude_profile(w, 1.0, method=m)
    ...                      for m in ('linear', 'idf')])
    >>> cplt.axes.shape
    (2, 1)
    """
    import matplotlib.pyplot as plt
    from matplotlib.transforms import blended_transform_factory

    if isinstance(profiles, PlatoonResponse):
        profiles = [profiles]
    if not profiles:
        raise ValueError("profiles must not be empty")
    first = profiles[0]
    n_vehicles = first.n_vehicles
    shown = [n_vehicles] if vehicles is None else [int(k) for k in vehicles]
    for k in shown:
        if not 1 <= k <= n_vehicles:
            raise ValueError(f"vehicles must lie in [1, {n_vehicles}], got {k}")
    scale = 1.0 if hz else 2 * np.pi
    if frequencies is None:
        verdict = first.string_stability()
        frequencies = [verdict.worst_omega / (2 * np.pi) * scale]
    if axes is None:
        fig, axes = plt.subplots(2, 1, figsize=(6.4, 6.4))
    axes = np.asarray(axes).reshape(2)
    fig = axes[0].figure
    lines = np.empty((2, 1), dtype=object)
    lines[0, 0], lines[1, 0] = [], []
    top, bottom = axes
    x_first = first.frequency_hz if hz else first.omega
    lines[0, 0] += top.plot(x_first, first.leader_amplitude, color="0.6",
                            linewidth=1.0, label="leader R")
    cross = blended_transform_factory(top.transData, top.transAxes)
    missing_label: str | None = "no value (not converged, or no stable candidate)"
    for profile in profiles:
        x = profile.frequency_hz if hz else profile.omega
        style = _style(profile.method)
        branch_label: str | None = f"{profile.label}: other stable"
        for count, k in enumerate(shown):
            row_style = dict(style)
            if count:
                row_style["alpha"] = max(0.4, 1 - 0.3 * count)
            lines[0, 0] += top.plot(x, profile.amplitude[k - 1],
                                    label=profile.label if count == 0 else None,
                                    **row_style)
            missing = ~np.isfinite(profile.amplitude[k - 1])
            if missing.any():
                lines[0, 0] += top.plot(x[missing], np.full(missing.sum(), 0.03),
                                        transform=cross, linestyle="none", marker="x",
                                        color="0.4", label=missing_label)
                missing_label = None
            if branches and profile.branches is not None:
                j, value = [], []
                for i, found in enumerate(profile.branches):
                    for branch in found[1:]:
                        if np.isfinite(branch.amplitude[k - 1]):
                            j.append(i)
                            value.append(branch.amplitude[k - 1])
                if j:
                    lines[0, 0] += top.plot(
                        x[j], value, linestyle="none", marker="o", markersize=4,
                        markerfacecolor="none", color=style.get("color"),
                        label=branch_label)
                    branch_label = None
    if len(shown) > 1:
        # name the vehicles' curves once, at the first profile's last value
        x = first.frequency_hz if hz else first.omega
        for k in shown:
            finite = np.flatnonzero(np.isfinite(first.amplitude[k - 1]))
            if finite.size:
                top.annotate(f"vehicle {k}", (x[finite[-1]], first.amplitude[k - 1,
                                                                          finite[-1]]),
                             xytext=(-4, 4), textcoords="offset points", ha="right",
                             fontsize="small")
    positions = np.arange(n_vehicles + 1)
    for index, frequency in enumerate(frequencies):
        marker = _MARKERS[index % len(_MARKERS)]
        for profile in profiles:
            grid = profile.frequency_hz if hz else profile.omega
            i = int(np.argmin(np.abs(grid - frequency)))
            values = np.concatenate([[profile.leader_amplitude[i]],
                                     profile.amplitude[:, i]])
            style = _style(profile.method)
            style.update(marker=marker, markersize=style.get("markersize", 4))
            unit = "Hz" if hz else "rad/s"
            lines[1, 0] += bottom.plot(positions, values, **style,
                                       label=f"{profile.label}, {grid[i]:.3g} {unit}")
    if log:
        top.set_yscale("log")
        values = np.concatenate([np.asarray(line.get_ydata(), float)
                                 for line in lines[1, 0]])
        values = values[np.isfinite(values) & (values > 0)]
        # a log scale only where the profile spans a range worth it
        if values.size and values.max() > 20 * values.min():
            bottom.set_yscale("log")
    top.set_xlabel("frequency  [Hz]" if hz else "frequency  [rad/s]")
    top.set_ylabel("amplitude  [m]")
    top.set_title(f"vehicle {shown[0]} of {n_vehicles}" if len(shown) == 1 else
                  f"vehicles {', '.join(map(str, shown))} of {n_vehicles}",
                  fontsize="medium")
    bottom.set_xlabel("vehicle (0 = leader)")
    bottom.set_ylabel("amplitude  [m]")
    bottom.set_xticks(positions)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    # beside the axes, not over the markers
    legend = top.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0),
                        borderaxespad=0.0)
    bottom.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  borderaxespad=0.0)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return ControlPlot(lines, axes.reshape(2, 1), fig, legend=legend)


def _cell(value, converged=True, multivalued=False):
    if not converged:
        return f"{'n/c':>11}"
    if not np.isfinite(value):
        return f"{'-':>11}"
    return f"{value:10.4g}{'*' if multivalued else ' '}"


def profile_table(
    profiles: Sequence[PlatoonResponse],
    *,
    frequency: float | None = None,
    hz: bool = True,
) -> str:
    """The profiles as text: last vehicle against frequency, verdicts, one profile.

    Parameters
    ----------
    profiles : list of PlatoonResponse
        On the same frequencies (e.g. one per method).
    frequency : float, optional
        Frequency of the along-the-string table, Hz if `hz` (default: where
        the first profile amplifies most).
    hz : bool, optional

    Returns
    -------
    str
        ``*`` marks a value with other stable branches, ``n/c`` a simulation
        that did not reach a periodic steady state, ``-`` no value.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat import Platoon
    >>> from avsat.scenarios import misjudged_model
    >>> platoon = Platoon([misjudged_model()] * 3)
    >>> w = 2 * np.pi * np.array([0.1, 0.2])
    >>> text = profile_table([platoon.amplitude_profile(w, 1.0, method=m)
    ...                       for m in ('linear', 'idf')])
    >>> print(text.splitlines()[2].rstrip())
      f [Hz]      R [m]     linear        idf
    """
    first = profiles[0]
    names = [p.label for p in profiles]
    lines = [f"## Amplitude of vehicle {first.n_vehicles} (the last) [m]", ""]
    header = "".join(f"{n:>10.10} " for n in names)
    lines.append(f"{'f [Hz]':>8} {'R [m]':>10} " + header)
    for i, (f, r) in enumerate(zip(first.frequency_hz, first.leader_amplitude,
                                   strict=True)):
        cells = [_cell(p.amplitude[-1, i],
                       True if p.converged is None else p.converged[-1, i],
                       p.multivalued[-1, i]) for p in profiles]
        lines.append(f"{f:8.4f} {r:10.4g} " + "".join(cells))
    lines += ["", "## String stability (max |F_k| over vehicles and frequencies)", ""]
    for p in profiles:
        lines.append(f"{p.label:>24}: {p.string_stability()!r}")
    scale = 1.0 if hz else 2 * np.pi
    if frequency is None:
        frequency = first.string_stability().worst_frequency_hz * scale
    grid = first.frequency_hz * scale
    i = int(np.argmin(np.abs(grid - frequency)))
    lines += ["", f"## Amplitude along the string at {grid[i]:.4g} "
                  f"{'Hz' if hz else 'rad/s'} [m]", ""]
    lines.append(f"{'vehicle':>8} " + header)
    lines.append(f"{'leader':>8} " + "".join(_cell(p.leader_amplitude[i])
                                              for p in profiles))
    for k in range(first.n_vehicles):
        cells = [_cell(p.amplitude[k, i],
                       True if p.converged is None else p.converged[k, i],
                       p.multivalued[k, i]) for p in profiles]
        lines.append(f"{k + 1:>8} " + "".join(cells))
    lines += ["", "* other stable branches exist; n/c: simulation not converged"]
    return "\n".join(lines)
