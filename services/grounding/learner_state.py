"""The learner's state as plain msgpack-able types, and the learner rebuilt from it.

Version 3 holds the null word's evidence; version 2 (per-situation evidence as units and weights,
before the null word) loads with ``null_word = 0`` and continues as it was learned. Any other
version is refused with a ValueError naming it.
"""

from __future__ import annotations

import numpy as np

from services.grounding.phrases import PhraseLearner
from services.grounding.records import Contribution, SituationRecord

STATE_VERSION = 3


def get_state(learner) -> dict:
    """The complete state of a :class:`~services.grounding.engine.CrossSituationalLearner`."""
    c = learner._counts
    nw, npc = len(c.units), len(c.percepts)
    wi, pj = np.nonzero(c.wp[:nw, :npc])
    state = {
        "version": STATE_VERSION,
        "mode": learner.mode,
        "params": dict(learner.params),
        "units": list(c.units),
        "percepts": list(c.percepts),
        "n_situations": learner.n_situations,
        "wo": c.wo[:nw].tolist(),
        "po": c.po[:npc].tolist(),
        "wp": [[int(a), int(b), float(c.wp[a, b])] for a, b in zip(wi, pj)],
        "phrases": c.phrases.get_state(),
        "situations": [[name, r.raw, r.percepts] + _contribution_state(r.contribution)
                       for name, r in learner._situations.items()],
        "stale": list(learner._strategy.stale),
        "feedback": [[int(u), int(p), bool(ok), float(at), said_in]
                     for (u, p), (ok, at, said_in) in learner._feedback.pairs.items()],
    }
    state.update(learner._strategy.get_state())
    return state


def _contribution_state(contribution: Contribution | None) -> list:
    if contribution is None:
        return []
    return [contribution.units.tolist(), contribution.weights.ravel().tolist(), contribution.null.tolist()]


def set_state(learner, state: dict) -> None:
    """Load ``state`` into a new learner made with the state's mode and parameters."""
    c = learner._counts
    for name in state["units"]:
        learner._unit(str(name))
    for name in state["percepts"]:
        learner._percept(str(name))
    nw, npc = len(c.units), len(c.percepts)
    c.wo[:nw] = state["wo"]
    c.po[:npc] = state["po"]
    for a, b, v in state["wp"]:
        c.wp[a, b] = v
    learner._strategy.set_state(state)
    c.phrases = PhraseLearner.from_state(state["phrases"])
    for name, raw, pids, *contrib in state["situations"]:
        pids = [int(p) for p in pids]
        record = SituationRecord([int(u) for u in raw], pids)
        if contrib:
            units = np.asarray(contrib[0], dtype=np.int64)
            weights = np.asarray(contrib[1], dtype=np.float64).reshape(len(units), len(pids))
            null = (np.asarray(contrib[2], dtype=np.float64) if len(contrib) > 2
                    else np.zeros(len(pids)))
            record.contribution = Contribution(units, weights, null)
        learner._situations[str(name)] = record
    for record in learner._situations.values():  # in learning order, as partial_fit kept them
        learner._note_heard(list(dict.fromkeys(record.raw)), record)
    # A pair saved without its situation (an older state) stays where it was said.
    learner._feedback.pairs = {(int(f[0]), int(f[1])): [bool(f[2]), float(f[3]), f[4] if len(f) > 4 else None]
                               for f in state.get("feedback", [])}
    learner._n_situations = int(state["n_situations"])
    learner._strategy.stale = dict.fromkeys(str(n) for n in state.get("stale", []))


def params_of(state: dict) -> tuple[str, dict]:
    """The mode and parameters to make the learner of ``state`` with (ValueError for an unknown version)."""
    version = state.get("version")
    if version not in (2, STATE_VERSION):
        raise ValueError(f"unsupported state version {version!r}")
    params = dict(state["params"])
    if version == 2:  # learned before the null word existed: continue without it
        params["null_word"] = 0.0
    # Learned before the whole-store re-alignment existed: continue as it learned.
    params.setdefault("realign_all_share", float("inf"))
    params.setdefault("realign_all_min", 0)
    return state["mode"], params
