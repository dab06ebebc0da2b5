"""Per-period harmonics and the detection of a periodic steady state.

A simulation driven by ``p_lead = R sin(omega t)`` is cut into windows of one
leader period, each sampled at ``N`` equally spaced points from the start of
the period (leader phase 0). `PeriodSums` accumulates, per case, the sums
that give the first harmonic and the mean of each signal it is given (by
default the seed's ``p``, ``v_tilde`` and ``a_cmd``, named ``p``, ``v`` and
``a``), and the power of the first (``p``). For a periodic signal the
rectangle rule on equally spaced samples is the discrete Fourier transform: a
harmonic k of the signal aliases onto the first only from k = N +- 1, so the
first harmonic of ``p`` (a C^1 signal whose Fourier coefficients fall like
k^-3) is exact to O(N^-3).

`SteadyStateMonitor` compares consecutive windows. The relative change of a
window against the window m periods earlier is the largest of

    max(|dP1|, |dP0|) / |P1|  and, per monitored signal x,  max(|dX1|, |dX0|) / scale_x

with P1, P0 the first harmonic and the mean of ``p``, X1, X0 those of x,
and ``scale_x = max(|X1|, ratio_x |P1|)``: ``ratio_x`` is what x is per unit
of p (for the seed's speed state ``v_tilde``, omega). The simulators monitor
every state of the loop besides p (`avsat.simulate`): a periodic steady state
is one whose whole state repeats, and the means catch the windup drift of an
integrator that a saturation holds open (``v_tilde`` for the seed, whose
speed limit hides it from p). A case is *periodic* when, for the last three
comparisons, the change shrinks geometrically and its extrapolated remaining
total, ``change / (1 - rho)``, is at most `rtol`; the contraction ``rho`` is
the larger of the last two ratios of changes, capped at ``1 - 1e-3`` (so a
drift below ``rtol / 1000`` per period is accepted as settled). A case is
*subharmonic* of order m (2 <= m <= `max_order`) when the same test passes
with lag m, over all m phases of the cycle, while consecutive periods still
differ by more than ``100 rtol``. A case is *diverged* when its harmonics
stop being finite or exceed ``1e8 R``. Otherwise it is still running, and
once the period budget is spent, *not settled*; or, proved earlier by
`avsat.early_stop` from the exact periodic orbit that holds it, *neutral*,
*quasi-periodic* or *slow*.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from . import compiled

if TYPE_CHECKING:
    from collections.abc import Sequence

    import numpy.typing as npt

__all__ = ["KINDS", "PeriodSums", "SteadyStateMonitor", "response_from_sums"]

RUNNING, PERIODIC, SUBHARMONIC, NOT_SETTLED, DIVERGED, NEUTRAL, SLOW, QUASI_PERIODIC = (
    range(8))
#: Names of the response kinds, indexed by the codes of `SteadyStateMonitor`
#: ('neutral', 'slow' and 'quasi-periodic' are set by `avsat.early_stop`,
#: never by the monitor itself).
KINDS = ("running", "periodic", "subharmonic", "not settled", "diverged", "neutral",
         "slow", "quasi-periodic")

#: Largest contraction per period that the extrapolation trusts.
_RHO_MAX = 1 - 1e-3
#: Consecutive periods must differ by this many rtol to call a case subharmonic.
_SUBHARMONIC_MARGIN = 100.0
#: Beyond this many R, a case counts as diverged.
_DIVERGED = 1e8
#: Largest number of floats `PeriodSums` buffers before adding to its sums.
_BUFFER_FLOATS = 1 << 17
#: Samples `PeriodSums` buffers at least where its sums are compiled.
_COMPILED_ROWS = 16


class PeriodSums:
    """Sums over one leader period of N samples, per case.

    Parameters
    ----------
    size : int
        Number of cases.
    n_samples : int
        Samples per period, taken at leader phases ``2 pi j / n_samples``.
    signals : sequence of str, optional
        Names of the signals added at each sample, in `add`'s order; the
        first is ``p``, whose power is summed too. Default ``('p', 'v',
        'a')``: the seed's ``p``, ``v_tilde`` and ``a_cmd``.

    Examples
    --------
    >>> import numpy as np
    >>> sums = PeriodSums(1, 8)
    >>> for j in range(8):
    ...     phase = 2 * np.pi * j / 8
    ...     sums.add(j, np.array([3 * np.sin(phase + 0.5)]), np.zeros(1), np.zeros(1))
    >>> np.round(sums.summary()["p_harmonic"], 12)
    array([2.63274769+1.43827662j])
    """

    def __init__(
        self, size: int, n_samples: int, signals: Sequence[str] = ("p", "v", "a")
    ) -> None:
        self.n_samples = int(n_samples)
        self.signals = tuple(signals)
        if not self.signals:
            raise ValueError("PeriodSums needs at least one signal (p)")
        angle = 2 * np.pi * np.arange(self.n_samples) / self.n_samples
        # Per sample, the weights of every signal in the sums: the first
        # harmonic's sin and cos, and 1 for the mean.
        self._weights = np.stack([np.sin(angle), np.cos(angle),
                                  np.ones(self.n_samples)], axis=1)
        self._buffer: npt.NDArray[np.float64] | None = None
        self._compiled = compiled.by_default()
        self.reset(size)

    def reset(self, size: int) -> None:
        """Start a new period for `size` cases."""
        # Samples wait in a buffer of at most _BUFFER_FLOATS and are summed a
        # buffer at a time: three row writes per sample cost the small batches
        # of the fast simulators less than ten running sums, and a big batch
        # buffers as little as one sample. Either way the sums run over the
        # samples in order, from 0: the running sums, bit for bit.
        count = len(self.signals)
        rows = max(1, min(self.n_samples, _BUFFER_FLOATS // (count * max(size, 1))))
        if self._compiled:
            # compiled sums read each running sum once per buffer, not per sample
            rows = min(self.n_samples, max(rows, _COMPILED_ROWS))
        if self._buffer is None or self._buffer.shape != (rows, count, size):
            self._buffer = np.empty((rows, count, size))
            self._phases = np.empty(rows, dtype=np.int64)
        self._filled = 0
        self._weighted = np.zeros((count, 3, size))
        self._square = np.zeros(size)
        self.count = 0

    def add(self, index: int, *values: npt.ArrayLike) -> None:
        """Add the samples at phase index `index` of the period.

        One array per signal, in the order of `signals` (the seed's default:
        ``add(index, p, v_tilde, a_cmd)``).
        """
        if self._filled == self._buffer.shape[0]:
            self._flush()
        row = self._buffer[self._filled]
        if len(values) != row.shape[0]:
            raise ValueError(f"add() takes {row.shape[0]} signals {self.signals}, "
                             f"got {len(values)}")
        for i, value in enumerate(values):
            row[i] = value
        self._phases[self._filled] = index
        self._filled += 1
        self.count += 1

    def _flush(self) -> None:
        """Add the buffered samples to the sums, in order, and empty the buffer."""
        samples = self._buffer[:self._filled]
        if self._compiled:
            compiled.period_sums(samples, self._weights, self._phases[:self._filled],
                                 self._weighted, self._square)
            self._filled = 0
            return
        # weighted[i, j] sums signal i times weight j.
        products = (samples[:, :, None, :]
                    * self._weights[self._phases[:self._filled], None, :, None])
        squares = samples[:, 0] * samples[:, 0]
        for product, sample_square in zip(products, squares, strict=True):
            self._weighted += product
            self._square += sample_square
        self._filled = 0

    def running_sums(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64],
                                    npt.NDArray[np.float64]]:
        """``(weights, weighted, square)`` for a caller that adds samples itself.

        The buffer is added first. ``weighted[i, j]`` sums signal i times
        ``weights[index, j]`` (sin, cos, 1 of the sample's phase index),
        ``square`` the first signal's square; a caller adds each sample as
        ``total + value * weight``, in order, and then reports the count
        with `added`.
        """
        self._flush()
        return self._weights, self._weighted, self._square

    def added(self, count: int) -> None:
        """`count` samples were added through `running_sums`."""
        self.count += int(count)

    def summary(self) -> dict[str, npt.NDArray[Any]]:
        """Harmonics of the period just completed.

        Returns
        -------
        dict of ndarray
            Per signal x of `signals`: ``x_harmonic``, the complex amplitude
            X of its first harmonic, in the convention ``x(t) ~ Im(X exp(j
            omega t))`` (so ``R sin(omega t)`` has X = R), and ``x_mean``;
            ``p_power``: the mean of the first signal's square.
        """
        if self.count != self.n_samples:
            raise RuntimeError(f"period incomplete: {self.count} of "
                               f"{self.n_samples} samples")
        self._flush()
        n = self.n_samples
        out = {}
        for name, sums in zip(self.signals, self._weighted, strict=True):
            out[name + "_harmonic"] = 2 * (sums[0] + 1j * sums[1]) / n
            out[name + "_mean"] = sums[2] / n
            if name == self.signals[0]:
                out[name + "_power"] = self._square / n
        return out


def response_from_sums(
    summary: dict[str, npt.NDArray[Any]],
    amplitude: float | npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.complex128], npt.NDArray[np.float64]]:
    """``F = P1 / R`` and the total harmonic distortion of p from a `summary`.

    THD = sqrt(power of p's harmonics 2, 3, ...) / (power of its first), from
    Parseval on the samples (the mean is excluded).
    """
    harmonic = summary["p_harmonic"]
    first_power = 0.5 * np.abs(harmonic) ** 2
    rest = summary["p_power"] - summary["p_mean"] ** 2 - first_power
    with np.errstate(divide="ignore", invalid="ignore"):
        thd = np.sqrt(np.maximum(rest, 0.0) / first_power)
    return harmonic / amplitude, thd


class SteadyStateMonitor:
    """Classify a batch of simulations, window by window (see the module notes).

    Parameters
    ----------
    omega, amplitude : ndarray
        Per case [rad/s] and [m].
    rtol : float
        Relative tolerance on the settled first harmonic.
    max_order : int
        Largest subharmonic order looked for.
    monitored : sequence of (str, array_like), optional
        Besides p, the signals whose harmonic and mean must settle, as
        ``(name, ratio)``: ``name`` as in the `PeriodSums` summary, ``ratio``
        per case (or scalar) the signal's size per unit of p (its scale
        floor, see the module notes). Default: the seed's ``(('v', omega),)``,
        the speed state ``v_tilde``.

    Attributes
    ----------
    status : ndarray of int
        Per case: 0 running, 1 periodic, 2 subharmonic, 3 not settled,
        4 diverged, 5 neutral, 6 slow, 7 quasi-periodic (names in `KINDS`;
        5-7 are set by `avsat.early_stop.EarlyVerdicts`).
    order : ndarray of int
        1 for periodic, m for subharmonic of order m, 0 otherwise.
    change : ndarray
        Latest extrapolated relative change at lag 1 (inf until known).
    last_change : ndarray
        Relative change of the latest window against the one before it
        (inf until there are two).
    periods : int
        Windows seen by the batch.
    age : ndarray of int
        Windows seen per case: `periods`, less the windows before a case
        was admitted (`admit`).
    """

    def __init__(
        self,
        omega: npt.ArrayLike,
        amplitude: npt.ArrayLike,
        *,
        rtol: float,
        max_order: int = 4,
        monitored: Sequence[tuple[str, npt.ArrayLike]] | None = None,
    ) -> None:
        self.omega = np.asarray(omega, dtype=float)
        self.amplitude = np.asarray(amplitude, dtype=float)
        if monitored is None:
            monitored = (("v", self.omega),)
        self.monitored = [(str(name), np.broadcast_to(np.asarray(ratio, dtype=float),
                                                      self.omega.shape))
                          for name, ratio in monitored]
        self.rtol = float(rtol)
        self.max_order = int(max_order)
        # The signals the test reads, one row each of a window's complex
        # array (a mean's imaginary part is 0): a batch that drops its decided
        # cases then subsets a few arrays, not one per signal and window.
        self._keys = ["p_harmonic", "p_mean"] + [
            name + suffix for name, _ in self.monitored
            for suffix in ("_harmonic", "_mean")]
        self._row = {key: row for row, key in enumerate(self._keys)}
        # The latest max_order windows, and for each of the latest
        # 3 max_order windows its changes against the max_order windows
        # before it (row lag - 1; NaN before there were lag of them). Each
        # change is computed once, when its window arrives, where every
        # period's test reads up to 3 lag of them per lag.
        self._lags = max(self.max_order, 1)
        self._windows: list[npt.NDArray[np.complex128]] = []
        self._changes: list[npt.NDArray[np.float64]] = []
        self.periods = 0
        n = self.omega.size
        self.status = np.zeros(n, dtype=np.int8)
        self.order = np.zeros(n, dtype=np.int64)
        self.change = np.full(n, np.inf)
        self.last_change = np.full(n, np.inf)
        self.age = np.zeros(n, dtype=np.int64)

    def admit(self, other: SteadyStateMonitor) -> None:
        """Append the cases of `other`, a new monitor of the same signals.

        The windows before their admission are NaN for them (as before a
        case's first windows), so their tests and `recent` read their own
        windows only: each is classified as if it ran alone.
        """
        if other.periods or other._keys != self._keys:
            raise ValueError(f"admit() needs a new monitor of the signals {self._keys}")
        n = other.omega.size
        for name in ("omega", "amplitude", "status", "order", "change", "last_change",
                     "age"):
            setattr(self, name, np.concatenate([getattr(self, name),
                                                getattr(other, name)]))
        self.monitored = [(name, np.concatenate([ratio, new]))
                          for (name, ratio), (_, new) in zip(
                              self.monitored, other.monitored, strict=True)]
        self._windows = [np.concatenate([window, np.full((window.shape[0], n), np.nan)],
                                        axis=1) for window in self._windows]
        self._changes = [np.concatenate([changes, np.full((changes.shape[0], n),
                                                          np.nan)], axis=1)
                         for changes in self._changes]

    def select(self, keep: npt.NDArray[np.bool_] | npt.NDArray[np.intp]) -> None:
        """Keep only the cases in `keep` (index array or mask)."""
        self.omega, self.amplitude = self.omega[keep], self.amplitude[keep]
        self.status, self.order = self.status[keep], self.order[keep]
        self.change = self.change[keep]
        self.last_change = self.last_change[keep]
        self.age = self.age[keep]
        self.monitored = [(name, ratio[keep]) for name, ratio in self.monitored]
        self._windows = [window[:, keep] for window in self._windows]
        self._changes = [changes[:, keep] for changes in self._changes]

    def _difference(self, newer, older):
        row = self._row
        first, mean = row["p_harmonic"], row["p_mean"]
        p1 = np.abs(newer[first])
        scale_p = np.maximum(p1, 1e-12 * self.amplitude)
        changes = [np.abs(newer[first] - older[first]) / scale_p,
                   np.abs(newer[mean].real - older[mean].real) / scale_p]
        for name, ratio in self.monitored:
            harmonic, mean = row[name + "_harmonic"], row[name + "_mean"]
            scale = np.maximum.reduce([np.abs(newer[harmonic]), ratio * p1,
                                       1e-12 * self.amplitude * ratio])
            changes += [np.abs(newer[harmonic] - older[harmonic]) / scale,
                        np.abs(newer[mean].real - older[mean].real) / scale]
        return np.maximum.reduce(changes)

    def _add_window(self, summary):
        """Keep the window just completed and its changes against the earlier."""
        window = np.array([summary[key] for key in self._keys], dtype=complex)
        changes = np.full((self._lags, self.omega.size), np.nan)
        for lag in range(1, min(self._lags, len(self._windows)) + 1):
            changes[lag - 1] = self._difference(window, self._windows[-lag])
        self._windows.append(window)
        self._changes.append(changes)
        if len(self._windows) > self._lags:
            del self._windows[0]
        if len(self._changes) > 3 * self._lags:
            del self._changes[0]

    def _settled(self, lag):
        """(passes, extrapolated change) for lag `lag`, over all its phases."""
        young = self.age < 4 * lag
        if young.all():
            return np.zeros(self.omega.size, dtype=bool), np.full(self.omega.size,
                                                                  np.inf)
        end = len(self._changes)
        # Changes of the last three groups of `lag` windows, each the max
        # over the `lag` phases of the cycle (newest group first).
        d0, d1, d2 = (np.maximum.reduce([
            changes[lag - 1]
            for changes in self._changes[end - (group + 1) * lag:end - group * lag]])
            for group in range(3))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.maximum(np.where(d0 == 0, 0.0, d0 / d1),
                                np.where(d1 == 0, 0.0, d1 / d2))
        # NaN and +inf count as no contraction (np.nan_to_num, slower)
        rho = np.clip(np.where(ratios < np.inf, ratios, 1.0), 0.0, _RHO_MAX)
        extrapolated = d0 / (1 - rho)
        if young.any():
            extrapolated = np.where(young, np.inf, extrapolated)
        return extrapolated <= self.rtol, extrapolated

    def update(self, summary: dict[str, npt.NDArray[Any]]) -> npt.NDArray[np.bool_]:
        """Add the window just completed; returns the mask of cases now decided."""
        self._add_window(summary)
        self.periods += 1
        self.age += 1
        running = self.status == RUNNING
        size = np.maximum(np.abs(summary["p_harmonic"]), np.abs(summary["p_mean"]))
        finite = np.logical_and.reduce([np.isfinite(v) for v in summary.values()])
        diverged = running & (~finite | (size > _DIVERGED * self.amplitude))
        self.status[diverged] = DIVERGED
        running &= ~diverged
        periodic, change = self._settled(1)
        self.change = np.where(running, change, self.change)
        now = running & periodic
        self.status[now] = PERIODIC
        self.order[now] = 1
        running &= ~now
        if self.periods > 1:
            self.last_change = np.where(self.age > 1, self._changes[-1][0],
                                        self.last_change)
        if running.any():
            distinct = self.last_change > _SUBHARMONIC_MARGIN * self.rtol
            for lag in range(2, self.max_order + 1):
                passes, _ = self._settled(lag)
                now = running & passes & distinct
                self.status[now] = SUBHARMONIC
                self.order[now] = lag
                running &= ~now
        return self.status != RUNNING

    def recent(self, key: str, count: int) -> npt.NDArray[Any]:
        """The last `count` windows' ``summary[key]``, oldest first.

        Parameters
        ----------
        key : str
            A signal the monitor tests: ``'p_harmonic'``, ``'p_mean'``, or a
            monitored signal's ``'_harmonic'`` or ``'_mean'``.
        count : int
            Windows wanted.

        Returns
        -------
        ndarray
            Shaped ``(n_cases, count)``, complex for a harmonic and real for
            a mean; NaN for windows not (or no longer) kept. The monitor keeps
            `max_order` windows, so a whole subharmonic cycle is there once it
            is recognised.
        """
        if key not in self._row:
            raise KeyError(f"the monitor keeps {self._keys}, not {key!r}")
        harmonic = key.endswith("_harmonic")
        out = np.full((self.omega.size, count), np.nan,
                      dtype=complex if harmonic else float)
        kept = self._windows[-count:] if count > 0 else []
        for column, window in enumerate(kept, start=count - len(kept)):
            value = window[self._row[key]]
            out[:, column] = value if harmonic else value.real
        return out

    def give_up(self, cases: npt.NDArray[np.bool_] | None = None) -> None:
        """Mark the cases still running as not settled (budget spent).

        `cases` (a mask) limits it to some; all by default.
        """
        running = self.status == RUNNING
        self.status[running if cases is None else running & cases] = NOT_SETTLED
