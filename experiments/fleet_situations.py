"""The fleet's situations: every simulated robot's features, drawn around one lab's concepts.

The perfect-percept path at the features level: the lab has one set of objects and actions, so each
of the 15 concepts (5 shapes, 5 colours, 5 actions) has one centre (a VFH-like 308-bin histogram
with a table-frame size, a 28-bin colour histogram, a 30-value action vector), and every
observation is drawn around its concept's centre with the robot's own noise. Robot ``k`` plays the
paper's scenario of seed ``seed + k`` under the namespace ``robot{k:02d}``; :mod:`experiments.fleet`
plays them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.messages import ActionFeatures, ObjectFeature, ObjectFeatures, Utterance, encode
from services.simulator.vocabulary import ACTIONS, COLORS, SHAPES, ground_truth, scenario

COLOR_BINS = 28


@dataclass
class RobotSituation:
    """One situation of one robot, encoded once (a republication sends the same bytes)."""

    namespace: str
    situation: str
    objects: bytes
    action: bytes
    utterance: bytes
    truth: dict[str, str]


def namespaces(n_robots: int) -> list[str]:
    return [f"robot{k:02d}" for k in range(n_robots)]


def fleet_situations(n_robots: int, per_robot: int = 125, seed: int = 0) -> dict[str, list[RobotSituation]]:
    """Every robot's situations, in the order it plays them.

    Parameters
    ----------
    n_robots : int
    per_robot : int
        Situations per robot, at most 125 (the scenario's).
    seed : int
        Seeds the concept centres; robot ``k`` plays ``scenario(seed + k)`` with noise seeded by
        ``(seed, k)``.

    Returns
    -------
    dict namespace -> list of RobotSituation
    """
    rng = np.random.default_rng(seed)
    shape_c = {s: (rng.dirichlet(np.full(308, 0.3)), rng.uniform(0.04, 0.3, 3)) for s in SHAPES}
    color_c = {c: rng.dirichlet(np.full(COLOR_BINS, 0.3)) for c in COLORS}
    action_c = {a: rng.normal(0, 1, 30) for a in ACTIONS}
    out = {}
    for k, ns in enumerate(namespaces(n_robots)):
        noise = np.random.default_rng([seed, k])
        sits = []
        for i, (combo, sentence) in enumerate(list(scenario(seed + k))[:per_robot]):
            sid = f"sit-{i:03d}"
            vfh, size = shape_c[combo.shape]
            obj = ObjectFeature(index=0, centroid=[0.0, 0.0, 1.0],
                                extent=[float(x) for x in size + noise.normal(0, 0.002, 3)], n_points=800,
                                shape=noise.dirichlet(vfh * 3000 + 1e-3).astype(np.float32),
                                color=noise.dirichlet(color_c[combo.color] * 2000 + 1e-3).astype(np.float32))
            vec = (action_c[combo.action] + noise.normal(0, 0.02, 30)).astype(np.float32)
            sits.append(RobotSituation(
                ns, sid,
                encode(ObjectFeatures(situation=sid, plane=[0.0, 0.0, 1.0, -0.7], objects=[obj])),
                encode(ActionFeatures(situation=sid, vector=vec, n_subactions=3)),
                encode(Utterance(situation=sid, text=sentence.text)),
                {"shape": f"shape:{combo.shape}", "color": f"color:{combo.color}", "action": f"action:{combo.action}"}))
        out[ns] = sits
    return out


def vocabulary_concepts() -> dict[str, object]:
    """Word -> ``"modality:name"`` concept (or the auxiliary marker) for :func:`score_mappings`."""
    return {w: (c if c[1] is None else f"{c[0]}:{c[1]}") for w, c in ground_truth().items()}
