"""A platoon as one saturated loop: every vehicle's blocks, chained by signal name.

The simulator of a platoon (`avsat.platoon_sim`) integrates the whole string
as one `avsat.SaturatedLoop`, so that the single-loop machinery (the
compiled view, `avsat.loopplan.LoopPlan`, `avsat.fastsim.BatchIntegrator`
with its switching-time splits and one `avsat.delayline.DelayLine` per
delay) runs it unchanged. `StringLoop` builds that loop from the vehicles'
own blocks:

* vehicle 1's blocks are taken as they are: its signals keep their names
  and it reads the platoon leader's ``p_lead``, ``v_lead``, ``a_lead``;
* vehicle k >= 2's blocks are copies with every signal, state and block
  name suffixed ``[k]``, except its leader inputs, which are renamed to
  vehicle k-1's ``p``, ``v`` and ``a``. A follower's ``(p_lead, v_lead,
  a_lead)`` is thus its predecessor's ``(p, v, a)`` at the same instant and
  at every Runge-Kutta stage: they are signals of one algebraic evaluation.

The string's view is block-triangular (vehicle k depends on vehicles < k
only), so its modes' eigenvalues are the union of the vehicles' own: the
step count is taken per vehicle (`avsat.platoon_sim.platoon_steps_per_period`)
and never from the string's 3^m modes. A one-vehicle string is the
vehicle's own loop, so a one-vehicle platoon is the single-vehicle fast
backend bit for bit.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import control as ct

from .loop import LEADER_SIGNALS, DelayBlock, SaturatedLoop, SaturationBlock

if TYPE_CHECKING:
    from collections.abc import Iterable

    from .loopview import LoopView

__all__ = ["StringLoop"]

#: The follower's signals that feed the next vehicle, per leader input.
LEAD_SOURCES = dict(zip(LEADER_SIGNALS, ("p", "v", "a"), strict=True))


def _suffixed(name, k):
    return name if k == 1 else f"{name}[{k}]"


class StringLoop:
    """The stacked loop of a platoon and where each vehicle's signals are in it.

    Parameters
    ----------
    models : sequence of SaturatedLoop
        The vehicles, first follower first (checked by `avsat.Platoon`).
    name : str, optional
        Name of the stacked loop.

    Attributes
    ----------
    models : tuple of SaturatedLoop
    loop : SaturatedLoop
        The whole string (vehicle 1's own loop for a one-vehicle platoon).
    state_offsets : tuple of int
        Where each vehicle's states start in ``loop.view.state_labels``; a
        vehicle's states keep their own order.
    delay_offsets : tuple of int
        Where each vehicle's positive delays start in ``loop.view``'s delays.

    Examples
    --------
    >>> from avsat.scenarios import default_model, lagged_model
    >>> string = StringLoop([lagged_model(0.5), default_model(accel=True)])
    >>> string.loop.view.state_labels
    ('v_tilde', 'p', 'a', 'v_tilde[2]', 'p[2]')
    >>> string.signal(2, "p_lead"), string.signal(2, "a_cmd")
    ('p', 'a_cmd[2]')
    """

    def __init__(
        self, models: Iterable[SaturatedLoop], name: str | None = None
    ) -> None:
        self.models = tuple(models)
        if len(self.models) == 1:
            self.loop = self.models[0]
        else:
            blocks = list(self.models[0].loop_blocks)
            for k, model in enumerate(self.models[1:], start=2):
                blocks += _renamed_blocks(model, k)
            self.loop = SaturatedLoop(blocks, name=name or "platoon")
        offsets, delays, n, q = [], [], 0, 0
        for model in self.models:
            offsets.append(n)
            delays.append(q)
            n += model.view.n_states
            q += model.view.q
        self.state_offsets, self.delay_offsets = tuple(offsets), tuple(delays)

    @property
    def view(self) -> LoopView:
        """The stacked loop's compiled view."""
        return self.loop.view

    def signal(self, k: int, name: str) -> str:
        """Name in the stacked loop of vehicle k's (1-based) signal `name`."""
        if name in LEADER_SIGNALS and k > 1:
            return _suffixed(LEAD_SOURCES[name], k - 1)
        return _suffixed(name, k)

    def states(self, k: int) -> range:
        """Indices of vehicle k's states in the stacked state vector (a range)."""
        start = self.state_offsets[k - 1]
        return range(start, start + self.models[k - 1].view.n_states)

    def delays(self, k: int) -> range:
        """Indices of vehicle k's positive delays among the stacked delay lines."""
        start = self.delay_offsets[k - 1]
        return range(start, start + self.models[k - 1].view.q)


def _renamed_blocks(model, k):
    """Copies of a vehicle's blocks for position k >= 2 of the string."""

    def rename(signal):
        if signal in LEADER_SIGNALS:
            return _suffixed(LEAD_SOURCES[signal], k - 1)
        return _suffixed(signal, k)

    lti, saturations, delays, _, _ = model._structure()
    out = []
    for block in lti:
        system = block.system
        out.append(ct.ss(system.A, system.B, system.C, system.D,
                         inputs=[rename(s) for s in block.inputs],
                         outputs=[rename(s) for s in block.outputs],
                         states=[_suffixed(s, k) for s in block.states],
                         name=_suffixed(block.name, k)))
    out += [SaturationBlock(b.saturation, rename(b.input), rename(b.output),
                            name=_suffixed(b.name, k)) for b in saturations]
    out += [DelayBlock(b.seconds, rename(b.input), rename(b.output),
                       name=_suffixed(b.name, k)) for b in delays]
    return out
