"""Coexisting steady states of the simulated frequency response.

With ``initial_state='candidates'``, `avsat.simulate.simulated_frequency_response`
starts one run from rest and one on the orbit predicted by each candidate of
`avsat.oscillation_candidates` (`_candidate_starts`), and merges the runs
that reached the same steady state (`_distinct_states`) into the
`SimulatedSteadyState` records of a point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import steady_state as ss
from .balance import FirstHarmonic

__all__ = ["SAME_STEADY_STATE", "SimulatedSteadyState"]

#: Two steady states are one when their F and mean of p differ by less than
#: this many rtol (relative to |F|).
SAME_STEADY_STATE = 100.0


@dataclass(frozen=True)
class SimulatedSteadyState(FirstHarmonic):
    """One distinct steady state reached by simulation at one grid point.

    Attributes
    ----------
    response : complex
        ``F = p / p_lead`` (first harmonic of p over one period, relative to
        ``R sin(wt)``); NaN for a subharmonic steady state.
    kind : str
        ``'periodic'`` or ``'subharmonic'``.
    order : int
        Periods per repetition (1 for periodic).
    from_rest : bool
        Reached by the simulation from rest.
    candidates : tuple of int
        Indices (into ``oscillation_candidates(model, omega, R)``) of the IDF
        candidates whose predicted orbit led here.
    thd : float
        Total harmonic distortion of p [-].
    dc_offset : float
        Mean of p over the period [m].
    periods : int
        Periods simulated from the start that reached it first.
    """

    response: complex
    kind: str
    order: int
    from_rest: bool
    candidates: tuple[int, ...] = field(default=())
    thd: float = math.nan
    dc_offset: float = math.nan
    periods: int = 0


def _candidate_starts(model, omega, amplitude):
    """Per point, the IDF candidates' states at t = 0 and delay history phasors.

    A candidate's ``initial_state`` is the n-tuple of the loop's states on
    its predicted orbit at t = 0 and its ``delay_phasors`` the phasors of
    the delay inputs. A candidate record of the seed's balance (a 2-tuple
    ``(v_tilde, p)`` and an ``accel_phasor``) is mapped onto the states of
    those labels, the others starting at 0, and onto a loop's one delay.
    """
    from .balance import oscillation_candidates  # lazy: balance is optional here

    view = model.view
    starts = []
    for w, r in zip(omega, amplitude, strict=True):
        try:
            found = oscillation_candidates(model, float(w), float(r))
        except ValueError:
            found = []   # no bounded candidate: only the run from rest
        starts.append([_candidate_start(view, c) for c in found])
    return starts


def _candidate_start(view, candidate):
    legacy = np.asarray(candidate.initial_state, dtype=float)
    if legacy.size == view.n_states:
        state = legacy
    else:
        state = np.zeros(view.n_states)
        for label, value in zip(("v_tilde", "p"), legacy, strict=False):
            if label in view.state_labels:
                state[view.state_labels.index(label)] = value
    phasors = getattr(candidate, "delay_phasors", None)
    if phasors is None:
        phasors = ([getattr(candidate, "accel_phasor", 0.0)] if view.q == 1
                   else np.zeros(view.q))
    return state, np.asarray(phasors, dtype=complex).reshape(view.q)


def _same(a, b, rtol):
    """Whether two steady-state records (dicts) are the same orbit.

    Periodic: the same F and mean of p. Subharmonic of order m: the same F
    of each of the m periods of the cycle, up to where the cycle starts.
    """
    if a["status"] != b["status"] or a["order"] != b["order"]:
        return False
    if a["status"] == ss.SUBHARMONIC:
        order = int(a["order"])
        first, second = a["cycle"][:order], b["cycle"][:order]
        scale = max(np.max(np.abs(first)), np.max(np.abs(second)), 1e-12)
        return any(np.all(np.abs(first - np.roll(second, shift))
                          <= SAME_STEADY_STATE * rtol * scale)
                   for shift in range(order))
    if a["status"] != ss.PERIODIC:
        return True
    scale = max(abs(a["response"]), abs(b["response"]), 1e-12)
    return (abs(a["response"] - b["response"]) <= SAME_STEADY_STATE * rtol * scale
            and abs(a["dc_offset"] - b["dc_offset"])
            <= SAME_STEADY_STATE * rtol * scale * a["amplitude"])


def _distinct_states(records, rtol):
    """Merge runs that reached the same steady state (records in start order)."""
    merged = []
    for record in records:
        if record["status"] not in (ss.PERIODIC, ss.SUBHARMONIC):
            continue
        for entry in merged:
            if _same(entry, record, rtol):
                entry["from_rest"] |= record["start"] < 0
                if record["start"] >= 0:
                    entry["candidates"].append(record["start"])
                break
        else:
            merged.append(dict(record, from_rest=record["start"] < 0,
                               candidates=[] if record["start"] < 0
                               else [record["start"]]))
    return [SimulatedSteadyState(
        response=complex(entry["response"]), kind=ss.KINDS[entry["status"]],
        order=int(entry["order"]), from_rest=bool(entry["from_rest"]),
        candidates=tuple(entry["candidates"]), thd=float(entry["thd"]),
        dc_offset=float(entry["dc_offset"]), periods=int(entry["periods"]))
        for entry in merged]
