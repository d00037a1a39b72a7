"""The messages of the wire contract (version 2, ``docs/contract.md``), as validated dataclasses.

Each type turns into a plain map with :meth:`to_wire` and back with :meth:`from_wire`, which checks
every field and raises :class:`~common.wire.ContractError` naming the first one that is wrong.
:func:`encode` and :func:`decode` add the msgpack layer and the payload size limit.

One module although it is long: the contract is one document, and a reader who asks "what may be on
the wire, and what is refused" finds every message, bound and check here, in the contract's order.

Arrays are numpy arrays in memory and packed arrays on the wire (see :mod:`common.wire`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

from common.wire import DEFAULT_MAX_BYTES, ContractError, pack_array, packb, unpack_array, unpackb

VFH_BINS = 308
ACTION_DIM = 30
FLOAT_DTYPES = ("<f4", "<f8")
INT_DTYPES = ("<i1", "<i2", "<i4", "<i8", "|i1", "<u1", "|u1", "<u2", "<u4", "<u8")

#: Physical plausibility bounds. Each is far beyond any real robot or tabletop scene, so that no
#: genuine message is refused, and far below the float32 extremes (3e38) a broken or hostile
#: producer sends, so that one such value never reaches clustering, where it would stretch the
#: embedding of every percept.
#:
#: Metres: a table-top RGB-D sensor sees up to ~10 m and a lidar ~300 m; 1 km bounds every point,
#: centroid, extent, viewpoint and plane offset.
MAX_METRES = 1e3
#: A histogram bin: the VFH and colour histograms are fractions (a block sums to 1) or, in PCL's
#: convention, percentages (a bin at most 100 + 100 / (N - 1)), never negative.
MAX_HISTOGRAM_BIN = 1e3
#: An action matrix entry: a change of a joint over a subaction (m, rad), a mean base velocity
#: (m/s) or a gripper flag; a mobile manipulator moves ~1 m/s and its joints a few rad.
MAX_ACTION_ENTRY = 1e3
#: A joint channel sample: a position (m, rad; a continuous joint may wind up many turns) or a
#: velocity (m/s, rad/s).
MAX_JOINT_VALUE = 1e6
#: Characters of an instruction: one spoken sentence is well under a thousand.
MAX_UTTERANCE_CHARS = 10_000
#: Percepts of one situation (its objects' shapes and colours and its action): a table holds tens
#: of objects, never thousands.
MAX_PERCEPTS_PER_SITUATION = 10_000

M = TypeVar("M", bound="Message")


# -- field checkers: each returns the clean value or raises ContractError(field, ...) -------------

def _req(d: dict, name: str) -> Any:
    if name not in d:
        raise ContractError(name, "missing")
    return d[name]


def _str(d: dict, name: str, *, nonempty: bool = False, default: str | None = None) -> str:
    if name not in d and default is not None:
        return default
    v = _req(d, name)
    if not isinstance(v, str):
        raise ContractError(name, f"expected a string, got {type(v).__name__}")
    if nonempty and not v.strip():
        raise ContractError(name, "must not be empty")
    return v


def _situation(d: dict) -> str:
    return _str(d, "situation", nonempty=True)


def _int(d: dict, name: str, *, minimum: int | None = None) -> int:
    v = _req(d, name)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ContractError(name, f"expected an integer, got {type(v).__name__}")
    if minimum is not None and v < minimum:
        raise ContractError(name, f"must be >= {minimum}, got {v}")
    return v


def _float(d: dict, name: str, *, default: float | None = None) -> float:
    if name not in d and default is not None:
        return default
    v = _req(d, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ContractError(name, f"expected a number, got {type(v).__name__}")
    if not math.isfinite(v):
        raise ContractError(name, "must be finite")
    return float(v)


def _bool(d: dict, name: str) -> bool:
    v = _req(d, name)
    if not isinstance(v, bool):
        raise ContractError(name, f"expected a boolean, got {type(v).__name__}")
    return v


def _vector(v: Any, name: str, n: int) -> list[float]:
    """A short fixed-length vector, given as a list of numbers or as a packed array."""
    if isinstance(v, dict):
        arr = unpack_array(v, name, dtype=FLOAT_DTYPES, shape=[n], allow_nan=False)
        return [float(x) for x in arr]
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise ContractError(name, f"expected {n} numbers")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ContractError(name, f"expected {n} finite numbers, got {x!r}")
        out.append(float(x))
    return out


def _bounded(arr: Any, name: str, limit: float, *, minimum: float | None = None, unit: str = ""):
    """``arr`` (an array or a list of numbers) unchanged; ContractError when a finite value is
    beyond ``limit`` in magnitude or below ``minimum``. NaN (an invalid reading) passes."""
    a = np.asarray(arr, dtype=np.float64) if not isinstance(arr, np.ndarray) else arr
    if a.size == 0:
        return arr
    if a.dtype.kind == "f" and minimum is None:
        # Two reductions that skip NaN, no temporary arrays: a 640x480 cloud in half the time.
        # Only a value beyond the limit needs the search below for the one to name.
        with np.errstate(invalid="ignore"):
            if np.fmax.reduce(a, axis=None) <= limit and np.fmin.reduce(a, axis=None) >= -limit:
                return arr
            if np.isnan(np.fmax.reduce(a, axis=None)):
                return arr  # all NaN: no finite value to refuse
    with np.errstate(invalid="ignore"):
        big = np.abs(a) > limit
        low = (a < minimum) if minimum is not None else None
    if big.any():
        worst = a[big].flat[0]
        raise ContractError(name, f"{float(worst):.3g}{unit} is not physically plausible (|value| <= {limit:g}{unit})")
    if low is not None and low.any():
        raise ContractError(name, f"{float(a[low].flat[0]):.3g}{unit} is below {minimum:g}{unit}")
    return arr


def _str_list(v: Any, name: str) -> list[str]:
    if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) for x in v):
        raise ContractError(name, "expected a list of strings")
    return list(v)


def _percept_list(v: Any, name: str) -> list[str]:
    if isinstance(v, (list, tuple)) and len(v) > MAX_PERCEPTS_PER_SITUATION:
        raise ContractError(name, f"{len(v)} percepts; a situation has at most {MAX_PERCEPTS_PER_SITUATION}")
    out = _str_list(v, name)
    for p in out:
        modality, sep, ident = p.partition(":")
        if not sep or not modality or not ident:
            raise ContractError(name, f"percept {p!r} is not of the form 'modality:id'")
    return out


class Message:
    """Base: every message maps to and from a plain dict with string keys."""

    max_bytes: ClassVar[int] = DEFAULT_MAX_BYTES

    def to_wire(self) -> dict:  # pragma: no cover - overridden
        raise NotImplementedError

    @classmethod
    def from_wire(cls: type[M], d: dict) -> M:  # pragma: no cover - overridden
        raise NotImplementedError


@dataclass
class PointCloud(Message):
    """One RGB-D frame.

    ``points`` is float32 ``[N, 3]`` in metres with NaN rows for invalid pixels; when ``height > 1``
    the cloud is organized, row-major ``height x width``. ``colors`` is uint8 ``[N, 3]`` RGB or None.
    """

    situation: str
    points: np.ndarray
    width: int
    height: int = 1
    colors: np.ndarray | None = None
    stamp: float = 0.0
    frame: str = "camera"
    viewpoint: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    max_bytes: ClassVar[int] = 64 * 1024 * 1024

    def to_wire(self) -> dict:
        d = {
            "situation": self.situation, "stamp": float(self.stamp), "frame": self.frame,
            "width": int(self.width), "height": int(self.height),
            "points": pack_array(np.asarray(self.points, dtype="<f4")),
            "viewpoint": [float(x) for x in self.viewpoint],
        }
        if self.colors is not None:
            d["colors"] = pack_array(np.asarray(self.colors, dtype=np.uint8))
        return d

    @classmethod
    def from_wire(cls, d: dict) -> PointCloud:
        situation = _situation(d)
        width = _int(d, "width", minimum=0)
        height = _int(d, "height", minimum=1)
        points = unpack_array(_req(d, "points"), "points", dtype="<f4", shape=[None, 3])
        if points.shape[0] != width * height:
            raise ContractError("points", f"{points.shape[0]} points but width x height = {width} x {height}")
        colors = None
        if d.get("colors") is not None:
            colors = unpack_array(d["colors"], "colors", dtype=("|u1", "<u1"), shape=[points.shape[0], 3])
        _bounded(points, "points", MAX_METRES, unit=" m")
        viewpoint = _bounded(_vector(d.get("viewpoint", [0.0, 0.0, 0.0]), "viewpoint", 3), "viewpoint",
                             MAX_METRES, unit=" m")
        return cls(situation=situation, points=points, width=width, height=height, colors=colors,
                   stamp=_float(d, "stamp", default=0.0), frame=_str(d, "frame", default="camera"),
                   viewpoint=viewpoint)


@dataclass
class JointSamples(Message):
    """A chunk of the joint stream: ``t`` float64 ``[T]`` s, ``channels`` name -> float ``[T]``.

    ``seq`` is the chunk's index within the situation's action, from 0, and with ``situation`` it
    identifies the chunk: a publisher sending the action again reuses the numbers, and a receiver
    keeps the first chunk of each ``(situation, seq)``. ``end`` is true on the last chunk. Channel
    values may contain NaN (a dropped sensor reading); the actions stage decides what to do with
    them. ``subaction`` is the teleoperator's per-sample subaction index, when known.
    """

    situation: str
    t: np.ndarray
    channels: dict[str, np.ndarray]
    seq: int
    end: bool = False
    subaction: np.ndarray | None = None

    max_bytes: ClassVar[int] = 16 * 1024 * 1024

    def to_wire(self) -> dict:
        d = {
            "situation": self.situation,
            "t": pack_array(np.asarray(self.t, dtype="<f8")),
            "channels": {k: pack_array(np.asarray(v, dtype="<f8")) for k, v in self.channels.items()},
            "seq": int(self.seq),
            "end": bool(self.end),
        }
        if self.subaction is not None:
            d["subaction"] = pack_array(np.asarray(self.subaction, dtype="<i4"))
        return d

    @classmethod
    def from_wire(cls, d: dict) -> JointSamples:
        situation = _situation(d)
        # Required since version 2: without it a re-sent chunk cannot be told from a new one.
        seq = _int(d, "seq", minimum=0)
        t = unpack_array(_req(d, "t"), "t", dtype=FLOAT_DTYPES, shape=[None], allow_nan=False).astype(np.float64)
        n = t.shape[0]
        raw = _req(d, "channels")
        if not isinstance(raw, dict):
            raise ContractError("channels", "expected a map of channel name -> array")
        channels = {}
        for name, arr in raw.items():
            if not isinstance(name, str):
                raise ContractError("channels", "channel names must be strings")
            channels[name] = _bounded(
                unpack_array(arr, f"channels.{name}", dtype=FLOAT_DTYPES + INT_DTYPES, shape=[n]).astype(np.float64),
                f"channels.{name}", MAX_JOINT_VALUE)
        subaction = None
        if d.get("subaction") is not None:
            subaction = unpack_array(d["subaction"], "subaction", dtype=INT_DTYPES, shape=[n]).astype(np.int64)
        return cls(situation=situation, t=t, channels=channels, seq=seq, end=_bool(d, "end"), subaction=subaction)


@dataclass
class Utterance(Message):
    """The instruction as spoken; ``tokens`` are units already segmented by a front end, if any."""

    situation: str
    text: str
    tokens: list[str] | None = None

    max_bytes: ClassVar[int] = 1024 * 1024

    def to_wire(self) -> dict:
        d = {"situation": self.situation, "text": self.text}
        if self.tokens is not None:
            d["tokens"] = list(self.tokens)
        return d

    @classmethod
    def from_wire(cls, d: dict) -> Utterance:
        tokens = None
        if d.get("tokens") is not None:
            tokens = _str_list(d["tokens"], "tokens")
            if not tokens:
                raise ContractError("tokens", "must not be empty when given")
        text = _str(d, "text", nonempty=tokens is None)
        for what, n in (("text", len(text)), ("tokens", sum(map(len, tokens or ())))):
            if n > MAX_UTTERANCE_CHARS:
                raise ContractError(what, f"{n} characters; an instruction has at most {MAX_UTTERANCE_CHARS}")
        return cls(situation=_situation(d), text=text, tokens=tokens)


@dataclass
class ObjectFeature:
    """One tabletop object: centroid and extent in metres, VFH ``[308]`` and colour histogram ``[K]``."""

    index: int
    centroid: list[float]
    extent: list[float]
    n_points: int
    shape: np.ndarray
    color: np.ndarray

    def to_wire(self) -> dict:
        return {
            "index": int(self.index), "centroid": [float(x) for x in self.centroid],
            "extent": [float(x) for x in self.extent], "n_points": int(self.n_points),
            "shape": pack_array(np.asarray(self.shape, dtype="<f4")),
            "color": pack_array(np.asarray(self.color, dtype="<f4")),
        }

    @classmethod
    def from_wire(cls, d: Any, where: str = "object") -> ObjectFeature:
        if not isinstance(d, dict):
            raise ContractError(where, "expected a map")
        try:
            return cls(
                index=_int(d, "index", minimum=0),
                centroid=_bounded(_vector(_req(d, "centroid"), "centroid", 3), "centroid", MAX_METRES, unit=" m"),
                extent=_bounded(_vector(_req(d, "extent"), "extent", 3), "extent", MAX_METRES, minimum=0.0,
                                unit=" m"),
                n_points=_int(d, "n_points", minimum=0),
                shape=_bounded(unpack_array(_req(d, "shape"), "shape", dtype="<f4", shape=[VFH_BINS],
                                            allow_nan=False), "shape", MAX_HISTOGRAM_BIN, minimum=0.0),
                color=_bounded(unpack_array(_req(d, "color"), "color", dtype="<f4", shape=[None], allow_nan=False),
                               "color", MAX_HISTOGRAM_BIN, minimum=0.0),
            )
        except ContractError as exc:
            raise ContractError(f"{where}.{exc.field}", exc.reason) from None


@dataclass
class ObjectFeatures(Message):
    """What perception found in one frame: the table plane ``[a, b, c, d]`` and the objects."""

    situation: str
    plane: list[float]
    objects: list[ObjectFeature]
    stamp: float = 0.0

    max_bytes: ClassVar[int] = 4 * 1024 * 1024

    def to_wire(self) -> dict:
        return {"situation": self.situation, "stamp": float(self.stamp),
                "plane": [float(x) for x in self.plane], "objects": [o.to_wire() for o in self.objects]}

    @classmethod
    def from_wire(cls, d: dict) -> ObjectFeatures:
        situation = _situation(d)
        objs = _req(d, "objects")
        if not isinstance(objs, list):
            raise ContractError("objects", "expected a list")
        objects = [ObjectFeature.from_wire(o, f"objects[{i}]") for i, o in enumerate(objs)]
        if len({o.color.shape[0] for o in objects}) > 1:
            raise ContractError("objects", "colour histograms of one message differ in length")
        plane = _bounded(_vector(_req(d, "plane"), "plane", 4), "plane", MAX_METRES)
        return cls(situation=situation, plane=plane, objects=objects,
                   stamp=_float(d, "stamp", default=0.0))


@dataclass
class ActionFeatures(Message):
    """The paper's 6x5 action matrix, row-major float32 ``[30]``, and how many subactions it had."""

    situation: str
    vector: np.ndarray
    n_subactions: int
    stamp: float = 0.0

    max_bytes: ClassVar[int] = 64 * 1024

    def to_wire(self) -> dict:
        return {"situation": self.situation, "stamp": float(self.stamp),
                "vector": pack_array(np.asarray(self.vector, dtype="<f4")), "n_subactions": int(self.n_subactions)}

    @classmethod
    def from_wire(cls, d: dict) -> ActionFeatures:
        return cls(situation=_situation(d),
                   vector=_bounded(unpack_array(_req(d, "vector"), "vector", dtype="<f4", shape=[ACTION_DIM],
                                                allow_nan=False), "vector", MAX_ACTION_ENTRY),
                   n_subactions=_int(d, "n_subactions", minimum=0), stamp=_float(d, "stamp", default=0.0))


@dataclass
class PerceptClusters(Message):
    """Percept IDs of one situation after a clustering run, and the earlier situations it relabeled.

    ``objects`` (optional, contract v2): per object of the situation's ObjectFeatures, in ``index``
    order, ``{"index": int, "percepts": [str]}``; ``action``: the action percept or None;
    ``relabeled_objects``: earlier situation -> its new ``objects``. A version-1 message has none
    of them (``objects`` and ``relabeled_objects`` empty, ``action`` None).
    """

    situation: str
    revision: int
    percepts: list[str]
    relabeled: dict[str, list[str]] = field(default_factory=dict)
    objects: list[dict] | None = None
    action: str | None = None
    relabeled_objects: dict[str, list[dict]] = field(default_factory=dict)

    max_bytes: ClassVar[int] = 16 * 1024 * 1024

    def to_wire(self) -> dict:
        out = {"situation": self.situation, "revision": int(self.revision), "percepts": list(self.percepts),
               "relabeled": {k: list(v) for k, v in self.relabeled.items()}}
        if self.objects is not None:
            out["objects"] = _objects_wire(self.objects)
            out["action"] = self.action
            out["relabeled_objects"] = {k: _objects_wire(v) for k, v in self.relabeled_objects.items()}
        return out

    @classmethod
    def from_wire(cls, d: dict) -> PerceptClusters:
        situation = _situation(d)
        raw = d.get("relabeled", {})
        if not isinstance(raw, dict):
            raise ContractError("relabeled", "expected a map situation -> percept list")
        relabeled = {}
        for k, v in raw.items():
            if not isinstance(k, str) or not k:
                raise ContractError("relabeled", "keys must be non-empty situation strings")
            relabeled[k] = _percept_list(v, f"relabeled.{k}")
        objects = None if d.get("objects") is None else _object_percepts(d["objects"], "objects")
        action = d.get("action")
        if action is not None:
            action = _percept_list([action], "action")[0]
        raw = d.get("relabeled_objects") or {}
        if not isinstance(raw, dict):
            raise ContractError("relabeled_objects", "expected a map situation -> objects list")
        relabeled_objects = {}
        for k, v in raw.items():
            if not isinstance(k, str) or not k:
                raise ContractError("relabeled_objects", "keys must be non-empty situation strings")
            relabeled_objects[k] = _object_percepts(v, f"relabeled_objects.{k}")
        return cls(situation=situation, revision=_int(d, "revision", minimum=0),
                   percepts=_percept_list(_req(d, "percepts"), "percepts"), relabeled=relabeled,
                   objects=objects, action=action, relabeled_objects=relabeled_objects)


def _objects_wire(objects: list[dict]) -> list[dict]:
    return [{"index": int(o["index"]), "percepts": list(o["percepts"])} for o in objects]


def _object_percepts(v: Any, name: str) -> list[dict]:
    """A PerceptClusters ``objects`` list: ``{"index": int >= 0, "percepts": [str]}``, indices rising."""
    if not isinstance(v, (list, tuple)):
        raise ContractError(name, "expected a list of {index, percepts}")
    if len(v) > MAX_PERCEPTS_PER_SITUATION:
        raise ContractError(name, f"{len(v)} objects; a situation has at most {MAX_PERCEPTS_PER_SITUATION}")
    out = []
    for k, o in enumerate(v):
        where = f"{name}[{k}]"
        if not isinstance(o, dict):
            raise ContractError(where, "expected a map {index, percepts}")
        index = o.get("index")
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise ContractError(f"{where}.index", f"expected an integer >= 0, got {index!r}")
        if out and index <= out[-1]["index"]:
            raise ContractError(where, f"index {index} after {out[-1]['index']}: objects go in rising index order")
        out.append({"index": index, "percepts": _percept_list(_req(o, "percepts"), f"{where}.percepts")})
    return out


@dataclass
class Feedback(Message):
    """A tutor's word about one situation: ``word`` refers (``correct``) or does not refer to the
    object ``object`` (an object index of the situation) or to the percept ``percept``; exactly one
    of the two is given."""

    situation: str
    word: str
    correct: bool
    object: int | None = None
    percept: str | None = None

    max_bytes: ClassVar[int] = 64 * 1024

    def to_wire(self) -> dict:
        d = {"situation": self.situation, "word": self.word, "correct": bool(self.correct)}
        if self.object is not None:
            d["object"] = int(self.object)
        if self.percept is not None:
            d["percept"] = self.percept
        return d

    @classmethod
    def from_wire(cls, d: dict) -> Feedback:
        word = _str(d, "word", nonempty=True)
        if len(word) > MAX_UTTERANCE_CHARS:
            raise ContractError("word", f"{len(word)} characters; a word has at most {MAX_UTTERANCE_CHARS}")
        obj = _int(d, "object", minimum=0) if d.get("object") is not None else None
        percept = (_percept_list([_str(d, "percept", nonempty=True)], "percept")[0]
                   if d.get("percept") is not None else None)
        if (obj is None) == (percept is None):
            raise ContractError("object", "give exactly one of 'object' and 'percept'")
        return cls(situation=_situation(d), word=word, correct=_bool(d, "correct"), object=obj, percept=percept)


def _entry_map(v: Any, name: str, target: str, *, senses: bool = False) -> dict[str, dict]:
    if not isinstance(v, dict):
        raise ContractError(name, "expected a map")
    out = {}
    for k, e in v.items():
        where = f"{name}.{k}"
        if not isinstance(e, dict):
            raise ContractError(where, "expected a map")
        try:
            entry = {target: _str(e, target), "count": _int(e, "count", minimum=0),
                     "confidence": _float(e, "confidence")}
            if senses and e.get("senses") is not None:
                entry["senses"] = _senses(e["senses"], entry)
        except ContractError as exc:
            raise ContractError(f"{where}.{exc.field}", exc.reason) from None
        out[k] = entry
    return out


def _senses(v: Any, first: dict) -> list[dict]:
    """A word's ``senses``: a non-empty list of ``{"percept", "count", "confidence"}`` whose first
    entry is the word's ``percept`` (an answer of version 1 has none; its entries decode without
    the key)."""
    if not isinstance(v, list) or not v:
        raise ContractError("senses", "expected a non-empty list")
    out = []
    for i, e in enumerate(v):
        if not isinstance(e, dict):
            raise ContractError(f"senses[{i}]", "expected a map")
        try:
            out.append({"percept": _str(e, "percept"), "count": _int(e, "count", minimum=0),
                        "confidence": _float(e, "confidence")})
        except ContractError as exc:
            raise ContractError(f"senses[{i}].{exc.field}", exc.reason) from None
    if out[0]["percept"] != first["percept"]:
        raise ContractError("senses", f"the first sense is {out[0]['percept']!r}, not the word's percept "
                                      f"{first['percept']!r}")
    if len({s["percept"] for s in out}) != len(out):
        raise ContractError("senses", "a percept is listed twice")
    return out


@dataclass
class Mappings(Message):
    """The learned lexicon: word -> percept (and every sense of a homonym, ``senses``) and
    percept -> word, with counts and confidences."""

    situations: int
    words: dict[str, dict] = field(default_factory=dict)
    percepts: dict[str, dict] = field(default_factory=dict)
    auxiliary: list[str] = field(default_factory=list)
    phrases: list[str] = field(default_factory=list)

    def to_wire(self) -> dict:
        return {"situations": int(self.situations), "words": self.words, "percepts": self.percepts,
                "auxiliary": list(self.auxiliary), "phrases": list(self.phrases)}

    @classmethod
    def from_wire(cls, d: dict) -> Mappings:
        return cls(situations=_int(d, "situations", minimum=0),
                   words=_entry_map(d.get("words", {}), "words", "percept", senses=True),
                   percepts=_entry_map(d.get("percepts", {}), "percepts", "word"),
                   auxiliary=_str_list(d.get("auxiliary", []), "auxiliary"),
                   phrases=_str_list(d.get("phrases", []), "phrases"))


@dataclass
class Interpretation(Message):
    """An instruction grounded word by word: ``grounded[i]`` is ``{"token", "percept", "auxiliary", "confidence"}``.

    Resolved against a scene (contract v2, ``situation=``): ``referent`` ``{"object": int or None,
    "confidence": float, "candidates": [{"object": int, "score": float}, ...]}`` and ``action``
    ``{"percept": str or None, "confidence": float}``; both None otherwise.
    """

    tokens: list[str]
    grounded: list[dict]
    referent: dict | None = None
    action: dict | None = None

    def to_wire(self) -> dict:
        out = {"tokens": list(self.tokens), "grounded": list(self.grounded)}
        if self.referent is not None:
            out["referent"] = self.referent
        if self.action is not None:
            out["action"] = self.action
        return out

    @classmethod
    def from_wire(cls, d: dict) -> Interpretation:
        tokens = _str_list(_req(d, "tokens"), "tokens")
        grounded = _req(d, "grounded")
        if not isinstance(grounded, list) or len(grounded) != len(tokens):
            raise ContractError("grounded", "expected one entry per token")
        for i, g in enumerate(grounded):
            if not isinstance(g, dict) or not isinstance(g.get("token"), str):
                raise ContractError(f"grounded[{i}]", "expected a map with a 'token' string")
            if g.get("percept") is not None and not isinstance(g["percept"], str):
                raise ContractError(f"grounded[{i}].percept", "expected a string or null")
        referent = d.get("referent")
        if referent is not None:
            if not isinstance(referent, dict):
                raise ContractError("referent", "expected a map {object, confidence, candidates}")
            obj = referent.get("object")
            if obj is not None and (isinstance(obj, bool) or not isinstance(obj, int)):
                raise ContractError("referent.object", "expected an integer or null")
            _float(referent, "confidence")
            candidates = referent.get("candidates", [])
            if not isinstance(candidates, list):
                raise ContractError("referent.candidates", "expected a list of {object, score}")
            for i, c in enumerate(candidates):
                if not isinstance(c, dict) or isinstance(c.get("object"), bool) or not isinstance(c.get("object"), int):
                    raise ContractError(f"referent.candidates[{i}]", "expected a map with an integer 'object'")
                _float(c, "score")
        action = d.get("action")
        if action is not None:
            if not isinstance(action, dict):
                raise ContractError("action", "expected a map {percept, confidence}")
            if action.get("percept") is not None and not isinstance(action["percept"], str):
                raise ContractError("action.percept", "expected a string or null")
            _float(action, "confidence")
        return cls(tokens=tokens, grounded=grounded, referent=referent, action=action)


def encode(msg: Message) -> bytes:
    """msgpack bytes of a message."""
    return packb(msg.to_wire())


def decode(cls: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Decode and validate ``payload`` as ``cls``; raises ContractError naming the wrong field."""
    return cls.from_wire(unpackb(payload, max_bytes=cls.max_bytes))
