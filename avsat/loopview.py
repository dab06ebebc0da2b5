"""The compiled view of a saturated loop: one linear-fractional form for every method.

A `LoopView` is built once per loop (`avsat.SaturatedLoop.view`). It holds
the loop as an LTI part closed by static saturations and pure delays::

    x' = A x + B s,         s = (w, u, e)         sources
    q  = C_q x + D_q s      for every named signal q
    w  = (p_lead, v_lead, a_lead)                 leader signals (zero if unused)
    u_i = sat_i(y_i)        y_i = C_y[i] x + D_y[i] s     i = 0 .. m-1
    e_k(t) = r_k(t - d_k)   r_k = C_r[k] x + D_r[k] s     k = 0 .. q-1

Only bounded saturations and positive delays are kept as such; an unbounded
saturation and a zero delay are identities and become part of the LTI part.
The saturations are in evaluation order: ``D_y[i]`` has no entry on the
output of saturation ``j >= i`` (the static graph is acyclic, which the loop
checked), so ``u`` is computed in one pass.

What the methods take from it:

* `frequency_matrices`: the LTI part at ``s = j omega`` (or any complex s)
  with the delays closed exactly, ``G_yw, G_yu`` (saturation inputs) and the
  same for the named outputs and the states: the linear method, the harmonic
  balance with ``U = diag(N) Y``, the incremental-DF test on
  ``I - G_yu diag(N_inc)``;
* `evaluate`: the right-hand side on numpy arrays, batched (the simulators);
* `mode_system`: for a mode (which saturations sit on which limit) the
  affine flow ``x' = A_m x + B_m w + b_m`` and the switching signals (the
  exact piecewise-linear orbits);
* `chain`: whether the saturations form one cycle driven at one of them,
  which reduces the harmonic balance to one amplitude (the seed's loop,
  with or without actuator lag, feed-forward and delay).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .loop import LEADER_SIGNALS

if TYPE_CHECKING:
    from collections.abc import Sequence

    import numpy.typing as npt

    from .loop import SaturatedLoop

__all__ = ["LoopView"]

N_LEADER = len(LEADER_SIGNALS)
# Relative size under which an entry of a transfer matrix is structurally zero.
_STRUCTURAL_ZERO = 1e-12
# Generic frequencies [rad/s] at which structural zeros are read.
_PROBE_OMEGA = (0.3712, 1.1937, 3.0518)


class LoopView:
    """Matrices, saturation table and delay lines of one `avsat.SaturatedLoop`.

    Attributes
    ----------
    n_states : int
    state_labels : tuple of str
    saturation_names : tuple of str
        Bounded saturations, in evaluation order.
    saturation_objects : tuple of Saturation
    saturation_inputs, saturation_outputs : tuple of str
    delay_names : tuple of str
        Positive delays.
    delays : ndarray
        Their lengths [s].
    delay_inputs, delay_outputs : tuple of str
    source_labels : tuple of str
        Columns of ``B`` and of every ``D`` row: the leader signals, the
        saturation outputs, the delay outputs.
    A, B : ndarray
    C_y, D_y, C_r, D_r : ndarray
        Rows of the saturation inputs and of the delay inputs.
    delay_graph : ndarray of bool, shape (q, q)
        ``[i, j]`` when delay input i depends on delay output j without
        dynamics (a chain of delays through gains and saturations).
    delay_order : tuple of int
        The delays in topological order of `delay_graph`; a cycle (a
        neutral delay loop) is refused with a `ValueError` naming its
        blocks.
    signal_rows : dict
        ``name -> (c, d)`` for every signal of the loop.
    roles : dict
        ``{'accel': i, 'velocity': j, 'jerk': k}`` for the saturations whose
        role is recognised (see `roles`).

    Examples
    --------
    >>> from avsat.scenarios import default_model
    >>> view = default_model(accel=True, velocity=True).view
    >>> view.state_labels, view.saturation_names
    (('v_tilde', 'p'), ('velocity_saturation', 'accel_saturation'))
    >>> G = view.frequency_matrices([1.0])
    >>> G.yu.shape, G.yw.shape
    ((1, 2, 2), (1, 2, 3))
    """

    def __init__(self, loop: SaturatedLoop) -> None:
        from .loop import _Lti, _static_gain

        lti, saturations, delays, _, _ = loop._structure()
        lti = list(lti)
        bounded, kept_delays = [], []
        for block in saturations:
            if block.saturation.is_bounded:
                bounded.append(block)
            else:
                lti.append(_identity(_static_gain, _Lti, block))
        for block in delays:
            if block.seconds > 0:
                kept_delays.append(block)
            else:
                lti.append(_identity(_static_gain, _Lti, block))
        self.loop = loop
        self._compile(lti, bounded, kept_delays)

    # -- compilation ---------------------------------------------------------
    def _compile(self, lti, saturations, delays):
        sources = list(LEADER_SIGNALS) + [b.output for b in saturations] \
            + [b.output for b in delays]
        source_index = {name: i for i, name in enumerate(sources)}
        internal = [signal for block in lti for signal in block.outputs]
        internal_index = {name: i for i, name in enumerate(internal)}
        n = sum(block.system.nstates for block in lti)
        n_src, n_int = len(sources), len(internal)
        n_in = sum(len(block.inputs) for block in lti)
        A = np.zeros((n, n))
        B = np.zeros((n, n_in))
        C = np.zeros((n_int, n))
        D = np.zeros((n_int, n_in))
        select_source = np.zeros((n_in, n_src))
        select_internal = np.zeros((n_in, n_int))
        labels = []
        xs = ins = outs = 0
        for block in lti:
            sys = block.system
            nx, ni, no = sys.nstates, len(block.inputs), len(block.outputs)
            A[xs:xs + nx, xs:xs + nx] = sys.A
            B[xs:xs + nx, ins:ins + ni] = sys.B
            C[outs:outs + no, xs:xs + nx] = sys.C
            D[outs:outs + no, ins:ins + ni] = sys.D
            for j, signal in enumerate(block.inputs):
                if signal in internal_index:
                    select_internal[ins + j, internal_index[signal]] = 1.0
                else:
                    select_source[ins + j, source_index[signal]] = 1.0
            labels += list(block.states)
            xs, ins, outs = xs + nx, ins + ni, outs + no
        # internal = C x + D (S_src s + S_int internal); acyclic, so solvable
        closure = np.linalg.solve(np.eye(n_int) - D @ select_internal,
                                  np.hstack([C, D @ select_source]))
        C_int, D_int = closure[:, :n], closure[:, n:]
        self.A = A + B @ select_internal @ C_int
        self.B = B @ select_source + B @ select_internal @ D_int
        rows = {}
        for i, name in enumerate(internal):
            rows[name] = (C_int[i], D_int[i])
        for j, name in enumerate(sources):
            unit = np.zeros(n_src)
            unit[j] = 1.0
            rows.setdefault(name, (np.zeros(n), unit))
        self.signal_rows = rows
        self.state_labels = tuple(labels)
        self.n_states = n
        order = _evaluation_order(saturations, rows, source_index)
        saturations = [saturations[i] for i in order]
        # re-index the sources in evaluation order
        permutation = list(range(N_LEADER)) + [N_LEADER + i for i in order] + \
            list(range(N_LEADER + len(order), n_src))
        self.B = self.B[:, permutation]
        self.signal_rows = {name: (c, d[permutation]) for name, (c, d) in rows.items()}
        self.source_labels = tuple(sources[i] for i in permutation)
        self.saturation_blocks = tuple(saturations)
        self.saturation_names = tuple(b.name for b in saturations)
        self.saturation_objects = tuple(b.saturation for b in saturations)
        self.saturation_inputs = tuple(b.input for b in saturations)
        self.saturation_outputs = tuple(b.output for b in saturations)
        self.delay_blocks = tuple(delays)
        self.delay_names = tuple(b.name for b in delays)
        self.delays = np.array([b.seconds for b in delays], dtype=float)
        self.delay_inputs = tuple(b.input for b in delays)
        self.delay_outputs = tuple(b.output for b in delays)
        self.C_y, self.D_y = self._rows(self.saturation_inputs)
        self.C_r, self.D_r = self._rows(self.delay_inputs)
        self.m = len(saturations)
        self.q = len(delays)
        self.delay_graph = _static_delay_graph(self)
        self.delay_order = _delay_order(self)
        self.roles = _roles(self)

    def _rows(self, names):
        n, n_src = self.n_states, len(self.source_labels)
        C = np.zeros((len(names), n))
        D = np.zeros((len(names), n_src))
        for i, name in enumerate(names):
            C[i], D[i] = self.signal_rows[name]
        return C, D

    def rows(
        self, names: Sequence[str]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """``(C, D)`` of some signals, stacked in the order of `names`."""
        return self._rows(tuple(names))

    @property
    def n_sources(self) -> int:
        """Columns of ``B``: 3 leader signals, m saturations, q delays."""
        return len(self.source_labels)

    @property
    def leader_slice(self) -> slice:
        return slice(0, N_LEADER)

    @property
    def saturation_slice(self) -> slice:
        return slice(N_LEADER, N_LEADER + self.m)

    @property
    def delay_slice(self) -> slice:
        return slice(N_LEADER + self.m, N_LEADER + self.m + self.q)

    # -- time domain -----------------------------------------------------------
    def evaluate(
        self,
        x: npt.ArrayLike,
        leader: npt.ArrayLike,
        delayed: npt.ArrayLike | None = None,
        *,
        signals: Sequence[str] = (),
    ) -> dict[str, npt.NDArray[np.float64]]:
        """Right-hand side and signals for states `x` (batched over trailing axes).

        Parameters
        ----------
        x : ndarray, shape (n_states, ...)
        leader : array_like, shape (3, ...)
            ``(p_lead, v_lead, a_lead)``; broadcast against `x`.
        delayed : ndarray, shape (q, ...), optional
            The delay outputs ``e_k = r_k(t - d_k)``; required when ``q > 0``.
        signals : sequence of str
            Named signals to return as well.

        Returns
        -------
        dict
            ``'dx'`` (n_states, ...), ``'y'`` and ``'u'`` (m, ...), ``'r'``
            (q, ...), and each name of `signals`.
        """
        x = np.asarray(x, dtype=float)
        shape = x.shape[1:]
        leader = np.broadcast_to(np.asarray(leader, dtype=float), (N_LEADER, *shape))
        parts = [leader]
        y = np.empty((self.m, *shape))
        u = np.empty((self.m, *shape))
        base = np.tensordot(self.C_y, x, axes=(1, 0)) + np.tensordot(
            self.D_y[:, :N_LEADER], leader, axes=(1, 0)) if self.m else y
        if self.q:
            if delayed is None:
                raise ValueError("the delay outputs are required for a loop "
                                 "with delays (the caller owns the history)")
            delayed = np.asarray(delayed, dtype=float)
            if delayed.shape != (self.q, *shape):
                delayed = np.array(np.broadcast_to(delayed, (self.q, *shape)))
            if self.m:
                base = base + np.tensordot(self.D_y[:, self.delay_slice], delayed,
                                           axes=(1, 0))
        for i in range(self.m):
            value = base[i]
            for j in range(i):
                gain = self.D_y[i, N_LEADER + j]
                if gain:
                    value = value + gain * u[j]
            y[i] = value
            u[i] = self.saturation_objects[i](value)
        parts.append(u)
        if self.q:
            parts.append(delayed)
        s = np.concatenate(parts, axis=0)
        out = {"dx": np.tensordot(self.A, x, axes=(1, 0))
               + np.tensordot(self.B, s, axes=(1, 0)),
               "y": y, "u": u}
        if self.q:
            out["r"] = (np.tensordot(self.C_r, x, axes=(1, 0))
                        + np.tensordot(self.D_r, s, axes=(1, 0)))
        # a saturation's input and output, and a delay's input, are reported
        # as the very arrays used above, so that u == sat(y) holds exactly
        exact = {name: y[i] for i, name in enumerate(self.saturation_inputs)}
        exact.update((name, u[i]) for i, name in enumerate(self.saturation_outputs))
        if self.q:
            exact.update((name, out["r"][k])
                         for k, name in enumerate(self.delay_inputs))
            exact.update((name, delayed[k])
                         for k, name in enumerate(self.delay_outputs))
        for name in signals:
            if name in exact:
                out[name] = exact[name]
                continue
            c, d = self.signal_rows[name]
            out[name] = (np.tensordot(c, x, axes=(0, 0))
                         + np.tensordot(d, s, axes=(0, 0)))
        return out

    # -- frequency domain ------------------------------------------------------
    def frequency_matrices(
        self,
        omega: npt.ArrayLike | None = None,
        *,
        s: npt.ArrayLike | None = None,
        outputs: Sequence[str] = ("p",),
    ) -> FrequencyMatrices:
        """The LTI part at ``s = j omega`` with the delays closed exactly.

        Parameters
        ----------
        omega : array_like, optional
            Frequencies [rad/s] (1-D); or give `s`.
        s : array_like of complex, optional
            Laplace variable (1-D), e.g. ``j omega + lambda``.
        outputs : sequence of str
            Named signals whose transfer rows to return as well.

        Returns
        -------
        FrequencyMatrices
            ``yw`` (k, m, 3) and ``yu`` (k, m, m) for the saturation inputs,
            ``zw`` (k, len(outputs), 3) and ``zu`` for the outputs, ``xw``
            and ``xu`` (k, n_states, ...) for the states, ``rw``, ``ru`` for
            the delay inputs, all with the delays closed; and ``s``.
        """
        if s is None:
            s = 1j * np.asarray(omega, dtype=float).ravel()
        s = np.asarray(s, dtype=complex).ravel()
        n, m, q = self.n_states, self.m, self.q
        k = s.size
        # states: X = (sI - A)^{-1} B S  for all sources at once
        if n:
            pencil = s[:, None, None] * np.eye(n) - self.A
            X = np.linalg.solve(pencil, np.broadcast_to(self.B, (k, *self.B.shape)))
        else:
            X = np.zeros((k, 0, self.n_sources), dtype=complex)
        C_z, D_z = self._rows(tuple(outputs))

        def rows_of(C, D):
            return np.einsum("ij,kjl->kil", C, X) + D

        Hy, Hr, Hz = rows_of(self.C_y, self.D_y), rows_of(self.C_r, self.D_r), \
            rows_of(C_z, D_z)
        wu = slice(0, N_LEADER + m)
        if q:
            delay = np.exp(-s[:, None] * self.delays[None, :])          # (k, q)
            Hre = Hr[:, :, self.delay_slice]
            # e = Delta (Hr_wu [w; u] + Hre e)  ->  e = (I - Delta Hre)^-1 Delta Hr_wu
            closing = np.linalg.solve(np.eye(q) - delay[:, :, None] * Hre,
                                      delay[:, :, None] * Hr[:, :, wu])
            Hy_wu = Hy[:, :, wu] + Hy[:, :, self.delay_slice] @ closing
            Hz_wu = Hz[:, :, wu] + Hz[:, :, self.delay_slice] @ closing
            X_wu = X[:, :, wu] + X[:, :, self.delay_slice] @ closing
            Hr_wu = Hr[:, :, wu] + Hre @ closing
        else:
            Hy_wu, Hz_wu, X_wu, Hr_wu = Hy[:, :, wu], Hz[:, :, wu], X[:, :, wu], \
                Hr[:, :, wu]
        lead, sat = slice(0, N_LEADER), slice(N_LEADER, N_LEADER + m)
        return FrequencyMatrices(
            s=s, outputs=tuple(outputs),
            yw=Hy_wu[:, :, lead], yu=Hy_wu[:, :, sat],
            zw=Hz_wu[:, :, lead], zu=Hz_wu[:, :, sat],
            xw=X_wu[:, :, lead], xu=X_wu[:, :, sat],
            rw=Hr_wu[:, :, lead], ru=Hr_wu[:, :, sat])

    @staticmethod
    def leader_vector(s: npt.ArrayLike) -> npt.NDArray[np.complex128]:
        """``(1, s, s^2)``: the leader's (P, V, A) per unit P_lead at s (k, 3)."""
        s = np.asarray(s, dtype=complex).ravel()
        return np.stack([np.ones_like(s), s, s * s], axis=1)

    def linear_response(self, omega: npt.ArrayLike) -> npt.NDArray[np.complex128]:
        """T(j omega) with the saturations as unit gains (omega >= 0, 1-D).

        At ``omega = 0`` the delays are identities and T(0) is the DC gain
        of the closed linear loop (the open LTI part has its integrators'
        poles there).
        """
        omega = np.asarray(omega, dtype=float).ravel()
        out = np.empty(omega.size, dtype=complex)
        positive = omega > 0
        if positive.any():
            G = self.frequency_matrices(omega[positive])
            w = self.leader_vector(G.s)[:, :, None]                     # (k, 3, 1)
            through = np.linalg.solve(np.eye(self.m) - G.yu, G.yw @ w) if self.m \
                else np.zeros((G.s.size, 0, 1))
            out[positive] = (G.zw @ w + G.zu @ through)[:, 0, 0]
        if (~positive).any():
            out[~positive] = self.dc_gain()
        return out

    def dc_gain(self) -> complex:
        """T(0): the closed linear loop's DC gain from p_lead to p (delays as 1)."""
        A, Bw = self.linear_matrices()
        c, d = self.linear_rows(("p",))
        # x0 = -A^-1 Bw w0 with w0 = (1, 0, 0)
        w0 = np.zeros(N_LEADER)
        w0[0] = 1.0
        x0 = -np.linalg.solve(A, Bw @ w0)
        return complex((c @ x0 + d @ w0)[0])

    # -- modes ------------------------------------------------------------------
    def mode_system(
        self, mode: Sequence[int], *, delays_as_identity: bool = True
    ) -> dict[str, Any]:
        """Affine flow of one mode of the piecewise-linear loop.

        Parameters
        ----------
        mode : sequence of int
            Per saturation (evaluation order): -1 at its lower limit, 0
            linear, +1 at its upper limit.
        delays_as_identity : bool
            Close each delay as ``e = r`` (the loop without its delays; the
            linear mode then gives `linear_matrices`). With False the delay
            outputs stay inputs of the mode.

        Returns
        -------
        dict
            ``A`` (n, n), ``Bw`` (n, 3), ``b`` (n,): ``x' = A x + Bw w + b``
            (plus ``Be e`` with the delays open); ``K`` (m, n), ``J`` (m, 3),
            ``k`` (m,): the saturation outputs ``u = K x + J w + k`` (plus
            ``Je e``); ``Cy``, ``Dyw``, ``dy`` (and ``Dye``): their inputs;
            ``Ce``, ``De``, ``ke``: the delay outputs when closed; with the
            delays open, ``Dre`` (q, q): the delay inputs' static dependence
            on the delay outputs (nonzero for a chain of delays).
        """
        mode = tuple(int(v) for v in mode)
        if len(mode) != self.m or any(v not in (-1, 0, 1) for v in mode):
            raise ValueError(f"mode must give -1, 0 or 1 for each of the {self.m} "
                             f"saturations, got {mode!r}")
        m, q = self.m, self.q
        lead, sat, dly = self.leader_slice, self.saturation_slice, self.delay_slice
        # u_i = s_i y_i + (1 - s_i) L_i,  y = Cy x + Dyw w + Dyu u + Dye e
        linear = np.array([v == 0 for v in mode], dtype=float)
        limits = np.array([0.0 if v == 0 else
                           (self.saturation_objects[i].lower if v < 0
                            else self.saturation_objects[i].upper)
                           for i, v in enumerate(mode)])
        Dyu = self.D_y[:, sat]
        solve = np.linalg.inv(np.eye(m) - linear[:, None] * Dyu)
        K = solve @ (linear[:, None] * self.C_y)
        J = solve @ (linear[:, None] * self.D_y[:, lead])
        Je = solve @ (linear[:, None] * self.D_y[:, dly])
        k = solve @ ((1 - linear) * limits)
        A = self.A + self.B[:, sat] @ K
        Bw = self.B[:, lead] + self.B[:, sat] @ J
        Be = self.B[:, dly] + self.B[:, sat] @ Je
        b = self.B[:, sat] @ k
        out = dict(mode=mode, A=A, Bw=Bw, b=b, K=K, J=J, k=k)
        if q and delays_as_identity:
            # e = r = Cr x + Drw w + Dru u + Dre e
            Ce = self.C_r + self.D_r[:, sat] @ K
            De = self.D_r[:, lead] + self.D_r[:, sat] @ J
            ke = self.D_r[:, sat] @ k
            Dre = self.D_r[:, dly] + self.D_r[:, sat] @ Je
            if np.any(Dre):
                # a chain of delays through static paths: Dre is nilpotent
                # (no cycle, checked when the view was built)
                closing = np.linalg.inv(np.eye(q) - Dre)
                Ce, De, ke = closing @ Ce, closing @ De, closing @ ke
            out.update(A=A + Be @ Ce, Bw=Bw + Be @ De, b=b + Be @ ke,
                       K=K + Je @ Ce, J=J + Je @ De, k=k + Je @ ke,
                       Ce=Ce, De=De, ke=ke)
        elif q:
            out.update(Be=Be, Je=Je,
                       Dre=self.D_r[:, dly] + self.D_r[:, sat] @ Je)
        Cy, Dyw, dy = self._rows_in_mode(out, self.C_y, self.D_y)
        out.update(Cy=Cy, Dyw=Dyw, dy=dy)
        if q and not delays_as_identity:
            out["Dye"] = self.D_y[:, dly] + Dyu @ Je
        return out

    def _rows_in_mode(self, system, C, D):
        lead, sat, dly = self.leader_slice, self.saturation_slice, self.delay_slice
        Cm = C + D[:, sat] @ system["K"]
        Dm = D[:, lead] + D[:, sat] @ system["J"]
        const = D[:, sat] @ system["k"]
        if self.q and "Ce" in system:
            Cm = Cm + D[:, dly] @ system["Ce"]
            Dm = Dm + D[:, dly] @ system["De"]
            const = const + D[:, dly] @ system["ke"]
        return Cm, Dm, const

    def mode_rows(
        self, system: dict[str, Any], names: Sequence[str]
    ) -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]
    ]:
        """``(C, D, const)`` of named signals in a mode of `mode_system`.

        The signal is ``C x + D w + const`` (plus its delay-output columns
        when the system keeps the delays open).
        """
        C, D = self._rows(tuple(names))
        return self._rows_in_mode(system, C, D)

    def linear_matrices(
        self,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """``(A, Bw)`` of the loop with unit saturations and delays as identities."""
        system = self.mode_system((0,) * self.m)
        return system["A"], system["Bw"]

    def linear_rows(
        self, names: Sequence[str]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Rows ``(C, D)`` (on x and w) of named signals in the linear mode."""
        C, D, _ = self.mode_rows(self.mode_system((0,) * self.m), names)
        return C, D

    # -- structure -------------------------------------------------------------
    def chain(self) -> tuple[int, ...] | None:
        """The saturations as one driven cycle, or None.

        Returns ``order``, a tuple of saturation indices starting at the
        *root*, when (at generic frequencies, delays closed):

        * with one saturation, always (its self-loop is the cycle);
        * with m >= 2, the input of each saturation after the root depends
          only on the output of the one before it (no leader signal, no
          other saturation), and the root's input only on the leader and the
          last one's output.

        Then, given the root's input amplitude, every other amplitude follows
        (``B_next = |G| N B``), and the harmonic balance is one real equation
        (`avsat.balance`). This is the seed's loop (acceleration then speed),
        with or without actuator lag, feed-forward and delay. None for other
        structures (e.g. a jerk limit, whose input depends on its own
        output), which use the general m-dimensional balance.
        """
        cached = self.__dict__.get("_chain")
        if cached is not None:
            return cached or None
        order = self._find_chain()
        self._chain = order or ()
        return order

    def _find_chain(self):
        m = self.m
        if m == 0:
            return None
        if m == 1:
            return (0,)
        G = self.frequency_matrices(np.array(_PROBE_OMEGA))
        scale_u = np.abs(G.yu).max() or 1.0
        scale_w = np.abs(G.yw).max() or 1.0
        link = (np.abs(G.yu) > _STRUCTURAL_ZERO * scale_u).any(axis=0)      # (m, m)
        driven = (np.abs(G.yw) > _STRUCTURAL_ZERO * scale_w).any(axis=(0, 2))
        if driven.sum() != 1 or np.any(np.diag(link)):
            return None
        root = int(np.flatnonzero(driven)[0])
        if link.sum(axis=1).max() != 1:
            return None
        # follow the unique predecessor links backwards from the root
        predecessor = {i: int(np.flatnonzero(link[i])[0]) for i in range(m)}
        successor = {}
        for i, j in predecessor.items():
            if j in successor:
                return None
            successor[j] = i
        order, node = [root], root
        while len(order) < m:
            node = successor.get(node)
            if node is None or node in order:
                return None
            order.append(node)
        if predecessor[root] != order[-1]:
            return None
        return tuple(order)


class FrequencyMatrices:
    """Transfer matrices of a `LoopView` at a set of points s (delays closed)."""

    __slots__ = ("outputs", "ru", "rw", "s", "xu", "xw", "yu", "yw", "zu", "zw")

    s: npt.NDArray[np.complex128]
    outputs: tuple[str, ...]
    yw: npt.NDArray[np.complex128]
    yu: npt.NDArray[np.complex128]
    zw: npt.NDArray[np.complex128]
    zu: npt.NDArray[np.complex128]
    xw: npt.NDArray[np.complex128]
    xu: npt.NDArray[np.complex128]
    rw: npt.NDArray[np.complex128]
    ru: npt.NDArray[np.complex128]

    def __init__(self, **fields: Any) -> None:
        for key, value in fields.items():
            setattr(self, key, value)


def _identity(static_gain, lti_type, block):
    system = static_gain(block.input, block.output, block.name)
    return lti_type(block.name, system, (block.input,), (block.output,), ())


def _evaluation_order(saturations, rows, source_index):
    """Order the saturations so that each depends only on earlier ones."""
    m = len(saturations)
    depends = {}
    for i, block in enumerate(saturations):
        _, d = rows[block.input]
        depends[i] = {j for j, other in enumerate(saturations)
                      if d[source_index[other.output]] != 0}
    order, done = [], set()
    while len(order) < m:
        ready = [i for i in range(m) if i not in done and depends[i] <= done]
        if not ready:  # the loop's own check refuses this first
            raise ValueError("algebraic loop between saturations")
        order.append(ready[0])
        done.add(ready[0])
    return order


def _roles(view):
    """Which saturation is the acceleration, speed and jerk limit, if recognised.

    By signal name: ``'velocity'`` outputs ``v``; ``'accel'`` takes
    ``a_cmd`` (directly, or through delays) or outputs ``a``; ``'jerk'``
    outputs ``j``. A model may override this (`avsat.CarFollowingModel`).
    """
    override = getattr(view.loop, "saturation_roles", None)
    names = view.saturation_names
    if override:
        return {role: names.index(name) for role, name in override.items()
                if name in names}
    delayed = {}
    for block in view.loop.delay_blocks:
        delayed[block.output] = block.input
    roles = {}
    for i, (source, target) in enumerate(zip(view.saturation_inputs,
                                             view.saturation_outputs, strict=True)):
        origin = source
        while origin in delayed:
            origin = delayed[origin]
        if target == "v":
            roles.setdefault("velocity", i)
        elif origin == "a_cmd" or target == "a":
            roles.setdefault("accel", i)
        elif target == "j":
            roles.setdefault("jerk", i)
    return roles


def _static_delay_graph(view):
    """``[i, j]``: delay input i depends on delay output j without dynamics."""
    m, lead = view.m, N_LEADER
    reach = view.D_y[:, lead + m:] != 0                          # (m, q): e -> y
    Dyu = view.D_y[:, lead:lead + m] != 0
    for _ in range(m):                                           # close u -> y
        reach = reach | ((Dyu.astype(int) @ reach.astype(int)) > 0)
    direct = view.D_r[:, lead + m:] != 0                         # e -> r
    through = (view.D_r[:, lead:lead + m] != 0).astype(int) @ reach.astype(int) > 0
    return direct | through


def _delay_order(view):
    """The delays in topological order of `delay_graph`, or a ValueError.

    An acyclic chain (a sensor delay, a static controller, an actuation
    delay) is an ordinary loop: each delay output is its input one delay
    ago. A cycle of static paths makes a delay input depend on its own
    value one round of delays earlier, a neutral loop, and is refused with
    the blocks of the cycle.
    """
    graph, q = view.delay_graph, view.q
    order, done = [], set()
    while len(order) < q:
        ready = [i for i in range(q) if i not in done
                 and all(j in done for j in np.flatnonzero(graph[i]))]
        if not ready:
            raise ValueError(_cycle_message(view, done))
        order.append(ready[0])
        done.add(ready[0])
    return tuple(order)


def _cycle_message(view, done):
    """Name the delay blocks of one static cycle among the delays not in `done`."""
    graph = view.delay_graph
    node = next(i for i in range(view.q) if i not in done)
    path = []
    while node not in path:
        path.append(node)
        # every delay left has a predecessor left (else it would be ready)
        node = next(int(j) for j in np.flatnonzero(graph[node]) if j not in done)
    cycle = path[path.index(node):][::-1]
    start = cycle.index(min(cycle))          # from the first in block order
    cycle = cycle[start:] + cycle[:start]
    names = " -> ".join(repr(view.delay_names[i]) for i in [*cycle, cycle[0]])
    return (f"a neutral delay loop through the delay blocks {names}: each one's "
            "input depends statically (through gains and saturations, without "
            "dynamics) on the previous one's output; put an integrator or a "
            "strictly proper block in the cycle")
