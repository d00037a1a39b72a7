"""Bytes on the wire: msgpack maps with numpy arrays inside, and JSON for generic clients.

A numeric array travels as ``{"dtype": "<f4", "shape": [N, 3], "data": <bin>}`` (numpy dtype
string, C order, little endian), as the wire contract says. Everything here is pure: bytes and
dicts in, bytes and dicts out; no Zenoh.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import msgpack
import numpy as np

MSGPACK = "application/msgpack"
JSON = "application/json"

#: Default upper bound for one payload. A 640x480 cloud with colours is ~4.6 MB; 32 MiB leaves
#: room for larger sensors while refusing a runaway producer before msgpack allocates for it.
DEFAULT_MAX_BYTES = 32 * 1024 * 1024
#: Longest list msgpack may build while decoding. No message has a longer one (a situation has at
#: most 10 000 percepts), and refusing it inside msgpack costs nothing, whereas a payload of a
#: million short strings would first become a million Python objects and only then be refused.
MAX_LIST_LEN = 100_000


class ContractError(ValueError):
    """A message that breaks the wire contract.

    Parameters
    ----------
    field : str
        Dotted path of the offending field (``"points"``, ``"objects[2].shape"``), or ``"payload"``.
    reason : str
        What is wrong, in words a client author can act on.
    """

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


def pack_array(a: np.ndarray) -> dict:
    """Encode an array as the contract's ``{"dtype", "shape", "data"}`` map (little endian, C order)."""
    a = np.asarray(a)
    if a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and not np.little_endian):
        a = a.astype(a.dtype.newbyteorder("<"))
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def unpack_array(
    obj: Any,
    field: str,
    dtype: str | Sequence[str] | None = None,
    shape: Sequence[int | None] | None = None,
    allow_nan: bool = True,
) -> np.ndarray:
    """Decode and check a packed array.

    Parameters
    ----------
    obj : dict
        The ``{"dtype", "shape", "data"}`` map.
    field : str
        Name used in errors.
    dtype : str or sequence of str, optional
        Accepted numpy dtype strings (``"<f4"``); any numeric dtype when None.
    shape : sequence of int or None, optional
        Expected shape; ``None`` entries match any length.
    allow_nan : bool
        When False, a NaN or infinity anywhere is an error.

    Returns
    -------
    numpy.ndarray
        A read-only view on the payload bytes when possible (no copy).
    """
    if not isinstance(obj, dict):
        raise ContractError(field, f"expected an array map {{dtype, shape, data}}, got {type(obj).__name__}")
    for key in ("dtype", "shape", "data"):
        if key not in obj:
            raise ContractError(field, f"array map lacks '{key}'")
    dt_str, shp, data = obj["dtype"], obj["shape"], obj["data"]
    if not isinstance(dt_str, str):
        raise ContractError(field, "dtype must be a numpy dtype string such as '<f4'")
    try:
        dt = np.dtype(dt_str)
    except (TypeError, ValueError, SyntaxError) as exc:  # numpy parses dtype strings with all three
        raise ContractError(field, f"unknown dtype {dt_str!r}") from exc
    if dt.shape or dt.kind not in "biuf":
        raise ContractError(field, f"dtype {dt_str!r} is not numeric")
    if dt.byteorder == ">":
        raise ContractError(field, f"dtype {dt_str!r} is big endian; the contract is little endian")
    accepted = [dtype] if isinstance(dtype, str) else list(dtype or [])
    if accepted and np.dtype(dt_str) not in [np.dtype(d) for d in accepted]:
        raise ContractError(field, f"dtype {dt_str} where {' or '.join(accepted)} is required")
    if not isinstance(shp, (list, tuple)) or not all(isinstance(s, int) and s >= 0 for s in shp):
        raise ContractError(field, f"shape must be a list of non-negative ints, got {shp!r}")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ContractError(field, "data must be binary")
    expected = math.prod(shp) * dt.itemsize
    if len(data) != expected:
        raise ContractError(field, f"data has {len(data)} bytes, shape {list(shp)} of {dt_str} needs {expected}")
    if shape is not None:
        if len(shp) != len(shape) or any(want is not None and want != got for want, got in zip(shape, shp)):
            want = ["*" if s is None else s for s in shape]
            raise ContractError(field, f"shape {list(shp)} where {want} is required")
    arr = np.frombuffer(data, dtype=dt).reshape(shp)
    if not allow_nan and dt.kind == "f" and not np.isfinite(arr).all():
        raise ContractError(field, "contains NaN or infinity where none is allowed")
    return arr


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return pack_array(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def packb(d: dict) -> bytes:
    """Encode a map as msgpack; numpy arrays inside become packed arrays."""
    return msgpack.packb(d, use_bin_type=True, default=_default)


#: What msgpack's exceptions that carry no message mean.
_MSGPACK_REASONS = {
    "StackError": "nested deeper than msgpack's limit",
    "FormatError": "a byte that starts no msgpack value",
    "ExtraData": "bytes after the first value",
    "OutOfData": "truncated",
}


def _msgpack_reason(exc: Exception) -> str:
    name = type(exc).__name__
    text = str(exc).strip()
    if "exceeds max_array_len" in text:
        return f"a list of {text.split()[0]} entries, more than the {MAX_LIST_LEN} any message has"
    if not text or name in ("StackError", "FormatError"):
        text = _MSGPACK_REASONS.get(name, "undecodable") + (f" ({text})" if text else "")
    return f"{name}: {text}"


def unpackb(payload: bytes | bytearray | memoryview, max_bytes: int = DEFAULT_MAX_BYTES) -> dict:
    """Decode a msgpack map, refusing oversize payloads and anything that is not a map with string keys."""
    n = len(payload)
    if n > max_bytes:
        raise ContractError("payload", f"{n} bytes exceeds the limit of {max_bytes}")
    try:
        d = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=False, max_array_len=MAX_LIST_LEN)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise ContractError("payload", f"not valid msgpack: {_msgpack_reason(exc)}") from exc
    if not isinstance(d, dict):
        raise ContractError("payload", f"must be a msgpack map, got {type(d).__name__}")
    if not all(isinstance(k, str) for k in d):
        raise ContractError("payload", "map keys must be strings")
    return d


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps_json(d: dict) -> bytes:
    """JSON for generic clients (arrays become nested lists, non-finite floats null)."""
    return json.dumps(_jsonable(d), ensure_ascii=False, separators=(",", ":")).encode()
