"""``groundling evaluate-segmentation DIR [--json]``: segmentation quality on labelled scenes.

Every ``*.pcd`` in DIR with a ``label`` field is segmented by :class:`PerceptionPipeline` with its
default configuration (the one the service uses), one fresh pipeline per scene (the scenes are not
a sequence). Labels follow the mOSD scheme: 0 invalid, 1-9 table, 20-29 the first object, 30-39 the
second, ... so the object of a point is ``label // 10`` for labels >= 20 (the dataset's own
"merged parts" reading: an occluded object seen in two pieces is still one object). With
``--parts`` every label >= 20 is its own object instead (the dataset's model-free reading).

A labelled object is *found* when some segment overlaps it with IoU >= 0.5 (IoU over point indices).
A segment finds one object at most (matched greedily by decreasing IoU), so precision = found
objects / segments and recall = found objects / labelled objects count the same matches; F1 is
their harmonic mean, all pooled over the objects of all scenes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from services.perception.pcd import PcdError, read_pcd
from services.perception.pipeline import PerceptionPipeline

IOU_FOUND = 0.5


def ground_truth(labels: np.ndarray, parts: bool = False) -> list[np.ndarray]:
    """Point indices of each labelled object of an mOSD scene.

    Parameters
    ----------
    labels : ndarray of int, shape (N,)
    parts : bool
        True: each label >= 20 is an object; False: ``label // 10`` is the object.
    """
    labels = np.asarray(labels).astype(np.int64).ravel()
    obj = np.where(labels >= 20, labels if parts else labels // 10, -1)
    return [np.flatnonzero(obj == k) for k in np.unique(obj[obj >= 0])]


def match_segments(objects: list[np.ndarray], segments: list[np.ndarray], n_points: int,
                   threshold: float = IOU_FOUND) -> int:
    """Number of labelled objects overlapped by some segment with IoU >= ``threshold``.

    Parameters
    ----------
    objects, segments : lists of ndarray of int
        Point indices (each list's members disjoint).
    n_points : int
        Size of the cloud the indices refer to.
    """
    if not objects or not segments:
        return 0
    seg_of = np.full(n_points, -1, dtype=np.int64)
    for k, s in enumerate(segments):
        seg_of[s] = k
    seg_sizes = np.array([len(s) for s in segments])
    candidates = []
    for i, o in enumerate(objects):
        hit = seg_of[o]
        hit = hit[hit >= 0]
        if len(hit) == 0:
            continue
        inter = np.bincount(hit, minlength=len(segments))
        iou = inter / (len(o) + seg_sizes - inter)
        candidates += [(float(iou[k]), i, int(k)) for k in np.flatnonzero(iou >= threshold)]
    # One segment finds one object at most (at IoU exactly 0.5 a segment could cover two halves).
    used_objects, used_segments = set(), set()
    for _, i, k in sorted(candidates, reverse=True):
        if i not in used_objects and k not in used_segments:
            used_objects.add(i)
            used_segments.add(k)
    return len(used_objects)


def scores(found: int, n_objects: int, n_segments: int) -> dict:
    """Precision, recall and F1 from the pooled counts (0 where undefined)."""
    precision = found / n_segments if n_segments else 0.0
    recall = found / n_objects if n_objects else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f1": f1}


def evaluate_scene(path, parts: bool = False, pipeline: PerceptionPipeline | None = None) -> dict:
    """Segment one labelled PCD; returns ``objects``, ``segments``, ``matched`` counts.

    Raises
    ------
    PcdError
        Unreadable file; ValueError when it has no ``label`` or no points.
    """
    cloud = read_pcd(path)
    if "label" not in cloud.fields or cloud.points is None:
        raise ValueError(f"{path}: no label or x/y/z field")
    pipeline = pipeline or PerceptionPipeline()
    result = pipeline.process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.origin)
    objects = ground_truth(cloud.fields["label"], parts)
    segments = [o.indices for o in result.objects]
    return {"objects": len(objects), "segments": len(segments),
            "matched": match_segments(objects, segments, len(cloud))}


def _natural_key(path: Path):
    stem = path.stem
    digits = "".join(ch for ch in stem if ch.isdigit())
    return (stem.rstrip("0123456789"), int(digits) if digits else -1, stem)


def evaluate_directory(directory, parts: bool = False, log=None) -> dict:
    """Evaluate every labelled ``*.pcd`` in ``directory``; the contract's JSON document."""
    files = sorted(Path(directory).glob("*.pcd"), key=_natural_key)
    per_scene = {}
    for path in files:
        try:
            per_scene[path.name] = evaluate_scene(path, parts)
        except (PcdError, ValueError, OSError) as exc:
            if log:
                log(f"skipping {path.name}: {exc}")
    found = sum(s["matched"] for s in per_scene.values())
    n_obj = sum(s["objects"] for s in per_scene.values())
    n_seg = sum(s["segments"] for s in per_scene.values())
    return {**scores(found, n_obj, n_seg), "scenes": per_scene}


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="DIR", help="folder of labelled PCD scenes (mOSD labels)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON document: precision, recall, f1, scenes")
    parser.add_argument("--parts", action="store_true",
                        help="count each label >= 20 as its own object (without it: label // 10)")


def run(name: str, args: argparse.Namespace) -> int:
    directory = Path(args.directory)
    if not directory.is_dir():
        print(f"error: {directory} is not a directory", file=sys.stderr)
        return 2
    result = evaluate_directory(directory, args.parts, log=lambda m: print(m, file=sys.stderr))
    if not result["scenes"]:
        print(f"error: no labelled PCD scene in {directory}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result))
        return 0
    for scene, s in result["scenes"].items():
        print(f"{scene:>16}  objects {s['objects']:2d}  segments {s['segments']:2d}  matched {s['matched']:2d}")
    n_obj = sum(s["objects"] for s in result["scenes"].values())
    print(f"{len(result['scenes'])} scenes, {n_obj} objects: precision {result['precision']:.3f}  "
          f"recall {result['recall']:.3f}  F1 {result['f1']:.3f}  (IoU >= {IOU_FOUND})")
    return 0
