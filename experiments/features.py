"""The experiment's features: each situation's frame rendered and perceived, and its joint stream
turned into the action feature, once (they do not depend on the learning order), and a cache of them.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from common.messages import PointCloud, decode, encode
from services.actions.features import extract as extract_action
from services.simulator.scenario import Scenario, Situation


@dataclass
class SituationFeatures:
    """What the perception and actions cores made of one situation's raw data.

    Attributes
    ----------
    situation : str
    objects : list of (ndarray (308,), ndarray (K,), ndarray (3,))
        VFH, colour histogram and size in the table's frame (``extent``: long, short, height,
        metres) of every object perception found (normally one), largest first: the order of the
        ObjectFeatures ``index`` the clustering core gets.
    action : ndarray of shape (30,)
        The 6 x 5 action matrix, row-major.
    n_subactions : int
    perceive_seconds, render_seconds : float
    object_truth : list of int
        Per object found, which object of the scene (its position in ``Scene.objects``, 0 the
        instruction's target) most of its points are on; -1 for none (scoring only, never learned).
    """

    situation: str
    objects: list[tuple[np.ndarray, ...]]
    action: np.ndarray
    n_subactions: int
    render_seconds: float = 0.0
    perceive_seconds: float = 0.0
    object_truth: list[int] = field(default_factory=list)


def _perception_pipeline():
    from services.perception.pipeline import PerceptionPipeline

    return PerceptionPipeline()


def perceive_objects(pipeline, sit: Situation, frame) -> list:
    """Run the perception core on one rendered frame; its DetectedObjects, largest first."""
    # Through the wire format and back, so that the core sees exactly what the service would.
    cloud = decode(PointCloud, encode(sit.cloud_message(frame)))
    result = pipeline.process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.viewpoint)
    return sorted(result.objects, key=lambda o: -o.n_points)


def _features(objects) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    return [(np.asarray(o.shape, np.float32), np.asarray(o.color, np.float32), np.asarray(o.extent, np.float32))
            for o in objects]


def perceive(pipeline, sit: Situation, frame) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Run the perception core on one rendered frame; (VFH, colour histogram, table-frame size) per object
    found, largest first."""
    return _features(perceive_objects(pipeline, sit, frame))


def object_truth(objects, frame) -> list[int]:
    """Per detected object, the scene object (position in ``Scene.objects``) most of its points are
    on by the frame's ground truth, or -1 when most are on none."""
    out = []
    for o in objects:
        votes = np.bincount(frame.instances[np.asarray(o.indices, np.int64)], minlength=2)
        out.append(int(np.argmax(votes)) - 1)
    return out


def situation_features(sit: Situation, use_marks: bool = True) -> SituationFeatures:
    """Render, perceive and extract the action of one situation.

    A fresh perception pipeline per situation: the head moves between situations, so there is no
    table plane worth tracking from the previous frame, and the features then depend on the
    situation alone (not on which situations came before, nor on how the work is split).
    """
    t0 = time.perf_counter()
    frame = sit.frame()
    t1 = time.perf_counter()
    detected = perceive_objects(_perception_pipeline(), sit, frame)
    t2 = time.perf_counter()
    traj = sit.trajectory
    act = extract_action(traj.t, traj.channels, traj.subaction, use_marks=use_marks)
    return SituationFeatures(sit.situation, _features(detected), np.asarray(act.vector, np.float32),
                             int(act.n_subactions), t1 - t0, t2 - t1, object_truth(detected, frame))


def _features_of(seed: int, prefix: str, objects: int, count: int, indices: Sequence[int],
                 use_marks: bool) -> list[SituationFeatures]:
    scenario = Scenario(seed, prefix, objects=objects, count=count)
    return [situation_features(scenario[i], use_marks) for i in indices]


def extract_features(scenario: Scenario, *, use_marks: bool = True, progress: Callable[[int], None] | None = None,
                     workers: int = 1) -> list[SituationFeatures]:
    """Render and perceive every situation's frame, and extract its action feature, once.

    Parameters
    ----------
    scenario : Scenario
    use_marks : bool
        Split actions by the teleoperator's subaction marks (as the actions service does when the
        stream carries them); False splits them from the channels alone.
    progress : callable, optional
        Called with the number of situations done since the last call.
    workers : int
        Processes (``spawn``) sharing the work; the features are the same for any number.

    Returns
    -------
    features : list of SituationFeatures
        In scenario order (index ``i`` is ``scenario[i]``).
    """
    n = len(scenario)
    if workers <= 1:
        out = []
        for sit in scenario:
            out.append(situation_features(sit, use_marks))
            if progress:
                progress(1)
        return out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    batches = [list(range(i, min(n, i + 5))) for i in range(0, n, 5)]
    results: dict[int, list[SituationFeatures]] = {}
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(_features_of, scenario.seed, scenario.prefix, scenario.objects, scenario.count, b,
                               use_marks): k for k, b in enumerate(batches)}
        from concurrent.futures import as_completed

        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            if progress:
                progress(len(results[futures[fut]]))
    return [f for k in range(len(batches)) for f in results[k]]



def save_features(path, seed: int, features: Sequence[SituationFeatures], use_marks: bool = True,
                  objects: int = 1) -> None:
    """Store extracted features (``.npz``) with the scenario seed and objects per scene, the action split and the
    :func:`features_code_digest` of the code that made them, so that a rerun can skip rendering and
    perception."""
    owner = [i for i, f in enumerate(features) for _ in f.objects]
    shapes = [o[0] for f in features for o in f.objects]
    np.savez_compressed(
        path, seed=seed, objects=int(objects), use_marks=bool(use_marks), code=features_code_digest(),
        object_truth=np.array([t for f in features for t in (f.object_truth or [-1] * len(f.objects))], np.int64),
        situation=np.array([f.situation for f in features]), owner=np.array(owner, dtype=np.int64),
        shape=np.stack(shapes) if shapes else np.zeros((0, 308), np.float32),
        color=np.stack([o[1] for f in features for o in f.objects]) if shapes else np.zeros((0, 1), np.float32),
        extent=np.stack([o[2] for f in features for o in f.objects]) if shapes else np.zeros((0, 3), np.float32),
        action=np.stack([f.action for f in features]), n_subactions=np.array([f.n_subactions for f in features]),
        render_seconds=np.array([f.render_seconds for f in features]),
        perceive_seconds=np.array([f.perceive_seconds for f in features]))


def load_features(path, seed: int, use_marks: bool = True, objects: int = 1,
                  any_code: bool = False) -> list[SituationFeatures]:
    """Features saved by :func:`save_features` for the same seed, objects per scene, action split and
    code (``any_code``: of whatever code made them, for replaying the very features an earlier run used).

    Raises
    ------
    ValueError
        The file holds another seed's or split's features, or was made by other code (or by a
        version of :func:`save_features` that did not record it).
    """
    with np.load(path) as z:
        if int(z["seed"]) != seed:
            raise ValueError(f"{path}: features of scenario seed {int(z['seed'])}, not {seed}")
        if int(z["objects"]) != objects:
            raise ValueError(f"{path}: features of scenes with {int(z['objects'])} objects, not {objects}")
        if bool(z["use_marks"]) != use_marks:
            raise ValueError(f"{path}: actions split {'by marks' if z['use_marks'] else 'automatically'}; "
                             f"asked for the other split")
        code = str(z["code"]) if "code" in z.files else "unrecorded"
        if code != features_code_digest() and not any_code:
            raise ValueError(f"{path}: features of code {code}, not of this code ({features_code_digest()})")
        found: list[list] = [[] for _ in z["situation"]]
        truth: list[list[int]] = [[] for _ in z["situation"]]
        shape, color, extent, on = z["shape"], z["color"], z["extent"], z["object_truth"]
        for k, i in enumerate(z["owner"]):
            found[int(i)].append((shape[k], color[k], extent[k]))
            truth[int(i)].append(int(on[k]))
        return [SituationFeatures(str(s), found[i], z["action"][i], int(z["n_subactions"][i]),
                                  float(z["render_seconds"][i]), float(z["perceive_seconds"][i]), truth[i])
                for i, s in enumerate(z["situation"])]


def features_code_digest() -> str:
    """A digest of the source that produces the features (simulator, perception, actions cores, this module).

    Naming a cache file after it makes the cache follow the code: any change to those packages
    gives a new name, so stale features are never reused.
    """
    import hashlib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "services"
    h = hashlib.sha256()
    for package in ("simulator", "perception", "actions"):
        for path in sorted((root / package).glob("*.py")):
            h.update(path.name.encode())
            h.update(path.read_bytes())
    # This module too: what perceive() keeps of each object (e.g. the extent) is part of the features.
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()[:16]


def features_path(cache_dir, seed: int, use_marks: bool = True, objects: int = 1, count: int = 125):
    """Where :func:`cached_features` keeps the features of ``seed`` (``objects`` per scene, ``count``
    situations) and this code in ``cache_dir``."""
    from pathlib import Path

    scenes = "" if objects == 1 else f"x{objects}n{count}"
    return Path(cache_dir) / (f"features-seed{seed}{scenes}-{'marks' if use_marks else 'auto'}-"
                              f"{features_code_digest()}.npz")


def cached_features(scenario: Scenario, cache_dir, *, use_marks: bool = True, workers: int = 1,
                    progress: Callable[[int], None] | None = None) -> list[SituationFeatures]:
    """:func:`extract_features`, kept in ``cache_dir`` under a name that changes with the code.

    The one feature cache: the tests' (in pytest's cache) and ``groundling experiment
    --features-cache DIR``.
    """
    path = features_path(cache_dir, scenario.seed, use_marks, scenario.objects, scenario.count)
    if path.exists():
        try:
            features = load_features(path, scenario.seed, use_marks, scenario.objects)
            if [f.situation for f in features] == [f"{scenario.prefix}{i:03d}" for i in range(len(scenario))]:
                return features
        except (ValueError, KeyError, OSError):
            pass  # unreadable, or written by an older save_features: made again below
    features = extract_features(scenario, use_marks=use_marks, progress=progress, workers=workers)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_features(path, scenario.seed, features, use_marks, scenario.objects)
    return features
