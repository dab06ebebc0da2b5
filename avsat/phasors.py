"""Phasors of harmonic-balance candidates from their gains, on any loop.

Given the gains n of the m bounded saturations at a candidate (from either
solver of `avsat.balance`), the first harmonics follow linearly from the
loop's view (``x(t) = Im(X exp(jwt))``, leader ``W = R (1, jw, -w^2)``)::

    Y = (I - G_yu diag n)^{-1} G_yw W,   U = diag(n) Y,
    X = G_xw W + G_xu U,   P = G_pw W + G_pu U,   r = G_rw W + G_ru U,

and with the bias-aware rule the means follow from the DC balance
(`bias_offsets`): in a periodic steady state ``A x0 + B_u U0 = 0`` (the
leader has zero mean; the delays are identities at DC). When this forces
``U0 = 0`` (`forced_zero_means`: integrators behind every saturation, as in
the seed's loop), each saturation's input bias is the zero-mean bias of its
rule at its amplitude, and ``x0`` lies in the null space of A with
``C_y x0 = b``. For the seed's loop ``mean p = -b_a / k1``. Otherwise (the
jerk-limited loops) the biases, the output means ``U0 = T b`` and
``x0 = X b`` solve the coupled DC system of `avsat.dcbalance`, and a signal's
mean takes the ``U0`` terms too (`_Fields.signal_mean`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import chainbalance as chainmod
from .dcbalance import coupled_biases, dc_structure, forced_zero_means
from .didf import PLAIN

if TYPE_CHECKING:
    import numpy.typing as npt

    from .loop import SaturatedLoop
    from .loopview import LoopView
    from .nonlinear import Saturation

__all__ = ["bias_offsets", "biased_regime", "forced_zero_means", "role_table"]


def _undelayed(loop, signal):
    """The signal before any chain of delay blocks that produces it."""
    delayed = {block.output: block.input for block in loop.delay_blocks}
    while signal in delayed:
        signal = delayed[signal]
    return signal


def role_table(
    loop: SaturatedLoop, view: LoopView
) -> dict[str, tuple[str | None, int | None, Saturation | None]]:
    """Per role ('accel', 'velocity'): (signal, index in `view` or None, saturation).

    The signal is the role saturation's input, before any delay. A role
    whose saturation is not in `view` (unbounded) keeps its signal and its
    `Saturation` (N = 1); a loop without the role gets ``(None, None, None)``.
    """
    cache = chainmod._cache(view)
    if "roles" in cache:
        return cache["roles"]
    names = getattr(loop, "saturation_roles", None) or {}
    blocks = {block.name: block for block in loop.saturation_blocks}
    table: dict[str, tuple[str | None, int | None, Saturation | None]] = {}
    for role in ("accel", "velocity"):
        index = view.roles.get(role)
        if index is not None:
            block = view.saturation_blocks[index]
        else:
            block = blocks.get(names.get(role))
            if block is None and loop.view.roles.get(role) is not None:
                block = loop.view.saturation_blocks[loop.view.roles[role]]
        if block is None:
            table[role] = (None, None, None)
        else:
            table[role] = (_undelayed(loop, block.input), index, block.saturation)
    cache["roles"] = table
    return table


def field_outputs(loop: SaturatedLoop, view: LoopView) -> tuple[str, ...]:
    """The named outputs the candidate fields read: ``'p'`` and the role signals."""
    roles = role_table(loop, view)
    signals = ["p"] + [roles[r][0] for r in ("accel", "velocity")
                       if roles[r][0] is not None]
    return tuple(dict.fromkeys(signals))


class _Fields:
    """Phasors and derived fields of M candidates given their gains.

    `matrices` is ``(G, W)`` already at each candidate's frequency, with the
    outputs `field_outputs` (the chain path has them); else they are
    computed here at the distinct frequencies.
    """

    def __init__(self, view, omega, amplitude, gains, amplitudes, rule,
                 matrices=None):
        loop = view.loop
        self.view, self.rule = view, rule
        roles = role_table(loop, view)
        if matrices is None:
            unique, inverse = np.unique(omega, return_inverse=True)
            G = view.frequency_matrices(unique, outputs=field_outputs(loop, view))
            W = view.leader_vector(G.s)[inverse]                   # (M, 3)

            def pick(a):
                return a[inverse]
        else:
            G, W = matrices

            def pick(a):
                return a

        m = view.m
        yw = np.einsum("kij,kj->ki", pick(G.yw), W)
        if m:
            matrix = np.eye(m) - pick(G.yu) * gains[:, None, :]
            y1 = np.linalg.solve(matrix, yw[:, :, None])[:, :, 0]      # per unit R
        else:
            y1 = np.zeros((omega.size, 0), dtype=complex)
        u1 = gains * y1
        zw = np.einsum("kij,kj->ki", pick(G.zw), W)
        z1 = zw + np.einsum("kij,kj->ki", pick(G.zu), u1)
        x1 = (np.einsum("kij,kj->ki", pick(G.xw), W)
              + np.einsum("kij,kj->ki", pick(G.xu), u1))
        r1 = (np.einsum("kij,kj->ki", pick(G.rw), W)
              + np.einsum("kij,kj->ki", pick(G.ru), u1))
        index = {name: i for i, name in enumerate(G.outputs)}
        R = amplitude[:, None]
        self.response = z1[:, index["p"]]
        self.signal = {name: z1[:, i] for name, i in index.items()}
        self.amplitude = amplitude
        self.gains = gains
        self.input_amplitudes = (np.abs(R * y1) if amplitudes is None
                                 else amplitudes)
        self.input_phases = np.angle(y1)
        self.state_phasors = R * x1
        self.delay_phasors = R * r1
        self.roles = roles
        sats = view.saturation_objects
        # the coupled DC balance where the loop does not force every output
        # mean to zero (`avsat.dcbalance`); the zero-mean rule elsewhere
        self.coupled = (coupled_biases(view) if rule is not PLAIN and m
                        and not forced_zero_means(view) else None)
        self.output_means = np.zeros_like(self.input_amplitudes)
        self.gain_jacobian = None
        self.regimes = np.empty(self.input_amplitudes.shape, dtype=object)
        if self.coupled is not None:
            solution = self.coupled.solve(self.input_amplitudes)
            biases = solution.biases
            self.output_means = solution.output_means
            self.gain_jacobian = solution.jacobian
            self.state_offsets = biases @ self.coupled.X.T
            for i, sat in enumerate(sats):
                self.regimes[:, i] = biased_regime(sat, self.input_amplitudes[:, i],
                                                   biases[:, i])
            self.input_biases = biases
            return
        biases = np.zeros_like(self.input_amplitudes)
        if rule is not PLAIN:                   # the plain rule's biases are 0
            for i, sat in enumerate(sats):
                _, biases[:, i] = rule.gain_and_bias(sat, self.input_amplitudes[:, i])
        self.input_biases = biases
        self.state_offsets = np.zeros(x1.shape)
        if rule is not PLAIN and m:
            self.state_offsets = bias_offsets(view, biases)
        for i, sat in enumerate(sats):
            self.regimes[:, i] = rule.regime(sat, self.input_amplitudes[:, i],
                                             biases[:, i])

    def role(self, role):
        """Legacy (amplitude, phase, gain, regime, bias) of a role, arrays (M,)."""
        signal, index, _ = self.roles[role]
        M = self.amplitude.size
        if signal is None:
            nan = np.full(M, np.nan)
            return nan, nan, np.ones(M), np.full(M, "linear", dtype=object), \
                np.zeros(M)
        z1 = self.signal[signal]
        amplitude = self.amplitude * np.abs(z1)
        phase = np.angle(z1)
        if index is not None:
            # the solver's own amplitude (equal to |z1| R up to rounding), so
            # that the gains recomputed from it are the candidate's
            amplitude = self.input_amplitudes[:, index]
            gain = self.gains[:, index]
            regime = self.regimes[:, index]
            bias = self.input_biases[:, index]
        else:
            gain = np.ones(M)
            regime = np.full(M, "linear", dtype=object)
            bias = self.signal_mean(signal)
        return amplitude, phase, gain, regime, bias

    def signal_mean(self, signal):
        """Mean of a named signal from the state and saturation-output means."""
        view = self.view
        c, d = view.signal_rows[signal]
        row = c + d[view.delay_slice] @ view.C_r if view.q else c
        if self.coupled is None:
            # the saturation outputs' means are 0
            return self.state_offsets @ row + 0.0
        sat = view.saturation_slice
        out_row = d[sat] + d[view.delay_slice] @ view.D_r[:, sat] if view.q else d[sat]
        return self.state_offsets @ row + self.output_means @ out_row + 0.0


def biased_regime(
    sat: Saturation, A: npt.ArrayLike, bias: npt.ArrayLike
) -> npt.NDArray[np.str_]:
    """Which limits ``bias + A sin(wt)`` reaches (strictly), for any limits.

    'linear', 'lower', 'upper' or 'both' (`avsat.didf.BIAS_AWARE.regime`
    with the bias taken as given also for symmetric limits); '' where the
    bias is NaN (no DC solution).
    """
    A, bias = np.broadcast_arrays(np.asarray(A, float), np.asarray(bias, float))
    index = ((bias - A < sat.lower).astype(int)
             + 2 * (bias + A > sat.upper).astype(int))
    names = np.asarray(("linear", "lower", "upper", "both"), dtype=object)[index]
    return np.where(np.isnan(bias), "", names)


def bias_offsets(
    view: LoopView, biases: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """State means x0 for given saturation input biases (U0 = 0 forced).

    In a periodic steady state the DC part of ``x' = A x + B s`` vanishes:
    with the delays closed as identities (``e0 = r0``) and the leader's mean
    zero, ``A_bar x0 + B_bar U0 = 0``. `forced_zero_means` checks that this
    forces ``U0 = 0``; then ``x0`` lies in the null space of ``A_bar`` and
    the biases fix it: ``C_bar_y x0 = b``.

    Parameters
    ----------
    view : LoopView
    biases : ndarray, shape (M, m)

    Returns
    -------
    ndarray, shape (M, n_states)

    Raises
    ------
    ValueError
        When the biases do not determine a consistent offset.
    """
    dc = dc_structure(view)
    basis, rows = dc["null_basis"], dc["bias_rows"]
    matrix = rows @ basis                                          # (m, k)
    if matrix.shape[0] == matrix.shape[1] and \
            np.linalg.matrix_rank(matrix) == matrix.shape[0]:
        z = np.linalg.solve(matrix, biases.T).T
    else:
        z = np.linalg.lstsq(matrix, biases.T, rcond=None)[0].T
        residual = np.abs(z @ matrix.T - biases).max(initial=0.0)
        if residual > 1e-9 * (1 + np.abs(biases).max(initial=0.0)):
            raise ValueError(
                f"the saturation biases of {view.loop.name!r} do not fix the "
                "loop's offsets consistently (the state means in the null space "
                "of the DC matrix cannot produce them); method='didf' needs "
                "independent input biases")
    return z @ basis.T + 0.0
