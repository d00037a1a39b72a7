"""What a query to the grounding service asks, checked: parameters, instruction text, scene.

Pure functions of the query's parameter string, payload and the service's scene book; each raises
:class:`QueryError`, whose message the node sends back in ``reply_err``. The node encodes and sends
the answers (:mod:`services.grounding.node`).
"""

from __future__ import annotations

import re
from urllib.parse import unquote

from common import namespaces as fleet
from common.wire import ContractError, unpackb
from services.grounding.scene_book import SceneBook

#: Characters of an instruction ``interpret`` grounds at most; a spoken instruction is a sentence.
MAX_INTERPRET_CHARS = 10_000


class QueryError(Exception):
    """A query that cannot be answered; its message goes back in ``reply_err``."""


_BAD_ESCAPE = re.compile(r"%(?![0-9A-Fa-f]{2})")


def parse_parameters(query_params: str) -> dict[str, str]:
    """``a=1;b=x%20y`` -> ``{"a": "1", "b": "x y"}`` (values percent-decoded), strictly.

    Raises
    ------
    QueryError
        A parameter given twice, a ``&`` (Zenoh separates parameters with ``;``, so ``&`` would end
        up inside a value), a malformed percent escape or one that is not UTF-8, a ``format`` other
        than ``json`` or ``msgpack``.
    """
    out: dict[str, str] = {}
    for part in filter(None, query_params.split(";")):
        if "&" in part:
            raise QueryError(f"{part!r}: separate parameters with ';', not '&' (a literal '&' is %26)")
        if _BAD_ESCAPE.search(part):
            raise QueryError(f"{part!r}: '%' must start a two-digit hex escape such as %20")
        k, _, v = part.partition("=")
        try:
            k, v = unquote(k, errors="strict"), unquote(v, errors="strict")
        except UnicodeDecodeError:
            raise QueryError(f"{part!r}: percent escapes are not UTF-8") from None
        if k in out:
            raise QueryError(f"parameter {k!r} given more than once")
        out[k] = v
    return out


def check_format(params: dict[str, str]) -> dict[str, str]:
    """``params``, when its ``format`` is one the service answers in."""
    if params.get("format", "msgpack") not in ("json", "msgpack"):
        raise QueryError(f"format={params['format']!r}: use json or msgpack")
    return params


def narrow_mappings(m: dict, params: dict[str, str]) -> dict:
    """The Mappings answer for a ``grounding/mappings`` query's parameters."""
    unknown = set(params) - {"word", "percept", "format"}
    if unknown:
        raise QueryError(f"unknown parameter(s) {sorted(unknown)}; use word=, percept= or format=json")
    if "word" in params and "percept" in params:
        raise QueryError("give word= or percept=, not both")
    if "word" in params:
        w = params["word"]
        return {**m, "words": {w: m["words"][w]} if w in m["words"] else {}, "percepts": {}}
    if "percept" in params:
        p = params["percept"]
        return {**m, "words": {}, "percepts": {p: m["percepts"][p]} if p in m["percepts"] else {}}
    return m


def interpret_text(params: dict[str, str], payload: bytes | None) -> str:
    """The instruction a ``grounding/interpret`` query asks about: ``text=``, else the payload
    (UTF-8 text, or a msgpack map ``{"text": ...}``)."""
    unknown = set(params) - {"text", "situation", "format"}
    if unknown:
        raise QueryError(f"unknown parameter(s) {sorted(unknown)}; use text=, situation= and format=json")
    text = params.get("text")
    if text is None and payload is not None:
        try:
            text = unpackb(payload).get("text")
        except ContractError:
            try:
                text = payload.decode("utf-8", errors="strict")
            except UnicodeDecodeError as exc:
                raise QueryError(f"the payload is neither msgpack nor UTF-8 text: {exc}") from None
    if not isinstance(text, str) or not text.strip():
        raise QueryError("give the instruction as text=<instruction> (or as the query payload)")
    if len(text) > MAX_INTERPRET_CHARS:
        raise QueryError(f"text of {len(text)} characters; an instruction has at most {MAX_INTERPRET_CHARS}")
    return text


def scene_objects(scenes: SceneBook, situation: str, namespace: str | None = None) -> list[dict]:
    """The objects of the scene a ``situation=`` parameter names (``latest``: the newest one
    clustered; ``namespace``: a robot's own key, which names its own situations)."""
    if not situation.strip():
        raise QueryError("situation= is empty: give a situation ID or latest")
    if situation == "latest":
        name = scenes.latest(namespace)
        if name is None:
            raise QueryError("situation=latest: no situation's objects have been clustered yet")
    else:
        name = situation if namespace is None else fleet.qualify(namespace, situation)
    objects = scenes.objects(name)
    if objects is None:
        raise QueryError(f"situation {situation!r}: no clustered objects known (not clustered yet, clustered "
                         f"without per-object percepts, or too long ago)")
    return objects
