"""Reading and writing PCD files (PCL's Point Cloud Data format, v0.7).

All three encodings are supported in both directions: ``ascii``, ``binary`` and
``binary_compressed`` (LZF, field-major layout as PCL writes it). Any field is
kept: ``x y z``, packed colour (``rgb`` as float or uint, ``rgba`` as uint),
``normal_x normal_y normal_z``, ``label``, ``curvature`` and any other field,
including fields with ``COUNT > 1`` (e.g. the ``vfh`` field of the files
``pcl_vfh_estimation`` writes). Padding fields named ``_`` are skipped.

One module although it is long: a PCD file is one header and three encodings that share it; the
reader and the writer are kept side by side so that every field layout is handled the same both ways.

pypcd4 (the tests' independent reader) is not used for reading because it
stores ``COUNT > 1`` fields of binary_compressed files in the wrong order
(PCL stores each field point-major, pypcd4 reads it element-major) and its
ascii reader requires single-space separators; its LZF binding (``lzf``,
package python-neo-lzf) is used.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import lzf
import numpy as np

__all__ = ["PcdCloud", "PcdError", "read_pcd", "write_pcd", "pack_rgb", "unpack_rgb"]

PathLike = Union[str, os.PathLike]

_PCD_TO_NUMPY = {
    ("F", 4): "<f4", ("F", 8): "<f8",
    ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8",
    ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
}
_NUMPY_TO_PCD = {np.dtype(v): k for k, v in _PCD_TO_NUMPY.items()}

# Fields that PcdCloud exposes as attributes; on writing they are generated
# from the attributes, not from ``fields``.
_XYZ = ("x", "y", "z")
_NORMALS = ("normal_x", "normal_y", "normal_z")
_COLOR_NAMES = ("rgb", "rgba")

_DEFAULT_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


class PcdError(ValueError):
    """A PCD file that cannot be parsed (bad header, truncated data, ...)."""


@dataclass
class PcdCloud:
    """A point cloud as stored in a PCD file.

    Attributes
    ----------
    points : ndarray of float32, shape (N, 3), or None
        x, y, z in metres (NaN rows for invalid pixels of organized clouds);
        None when the file has no x/y/z fields (e.g. a VFH descriptor file).
    colors : ndarray of uint8, shape (N, 3), or None
        R, G, B unpacked from an ``rgb`` or ``rgba`` field.
    normals : ndarray of float32, shape (N, 3), or None
        ``normal_x``, ``normal_y``, ``normal_z``.
    fields : dict of str -> ndarray
        Every field of the file under its own name, as stored: shape (N,) for
        ``COUNT 1``, (N, COUNT) otherwise; dtype from TYPE/SIZE. On writing,
        entries named x/y/z, rgb/rgba (except as the source of alpha) and
        normal_* are regenerated from the attributes above; the others are
        written as they are.
    width, height : int
        ``height == 1`` for an unorganized cloud, else row-major
        ``height x width`` (N == width * height).
    viewpoint : ndarray of float64, shape (7,)
        Sensor pose ``tx ty tz qw qx qy qz`` (PCD ``VIEWPOINT``).
    """

    points: Optional[np.ndarray]
    colors: Optional[np.ndarray] = None
    normals: Optional[np.ndarray] = None
    fields: dict = field(default_factory=dict)
    width: int = 0
    height: int = 1
    viewpoint: np.ndarray = field(default_factory=lambda: np.array(_DEFAULT_VIEWPOINT))

    def __post_init__(self):
        n = len(self)
        if self.width == 0 and self.height == 1:
            self.width = n
        self.viewpoint = np.asarray(self.viewpoint, dtype=np.float64).reshape(7)

    def __len__(self) -> int:
        for a in (self.points, self.colors, self.normals):
            if a is not None:
                return int(a.shape[0])
        for a in self.fields.values():
            return int(a.shape[0])
        return 0

    @property
    def origin(self) -> np.ndarray:
        """Sensor origin ``[tx, ty, tz]`` (float64, shape (3,))."""
        return self.viewpoint[:3].copy()

    @property
    def is_organized(self) -> bool:
        return self.height > 1


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """Unpack PCL's packed colour (uint32 ``0xAARRGGBB`` or the same bits as float32).

    Parameters
    ----------
    packed : ndarray, shape (N,), dtype uint32 or float32

    Returns
    -------
    colors : ndarray of uint8, shape (N, 3), RGB
    """
    u = np.ascontiguousarray(packed)
    if u.dtype.itemsize != 4:
        raise PcdError(f"packed colour must be 4 bytes per point, got {u.dtype}")
    u = u.view("<u4")
    out = np.empty((u.shape[0], 3), dtype=np.uint8)
    out[:, 0] = (u >> 16) & 0xFF
    out[:, 1] = (u >> 8) & 0xFF
    out[:, 2] = u & 0xFF
    return out


def pack_rgb(colors: np.ndarray, alpha: Union[int, np.ndarray] = 255) -> np.ndarray:
    """Pack RGB (uint8, shape (N, 3)) into PCL's uint32 ``0xAARRGGBB`` (shape (N,))."""
    c = np.asarray(colors).astype(np.uint32)
    a = np.asarray(alpha).astype(np.uint32)
    return (a << 24) | (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


# --------------------------------------------------------------------------- reading

def _parse_header(f) -> dict:
    header: dict = {}
    while True:
        raw = f.readline()
        if not raw:
            raise PcdError("PCD header ended before a DATA line")
        line = raw.decode("ascii", errors="replace").strip()
        if not line or line.startswith("#"):
            continue
        key, _, rest = line.partition(" ")
        key = key.upper()
        values = rest.split()
        header[key] = values
        if key == "DATA":
            break
    for required in ("FIELDS", "SIZE", "TYPE"):
        if required not in header:
            raise PcdError(f"PCD header has no {required} line")
    names = header["FIELDS"]
    n_fields = len(names)
    sizes = [int(s) for s in header["SIZE"]]
    types = [t.upper() for t in header["TYPE"]]
    counts = [int(c) for c in header.get("COUNT", ["1"] * n_fields)]
    if not (len(sizes) == len(types) == len(counts) == n_fields):
        raise PcdError("PCD header: FIELDS, SIZE, TYPE and COUNT differ in length")
    for t, s in zip(types, sizes):
        if (t, s) not in _PCD_TO_NUMPY:
            raise PcdError(f"PCD header: unsupported TYPE {t} SIZE {s}")
    width = int(header.get("WIDTH", ["0"])[0])
    height = int(header.get("HEIGHT", ["1"])[0])
    points = int(header["POINTS"][0]) if "POINTS" in header else width * height
    if width * height != points:
        raise PcdError(f"PCD header: WIDTH*HEIGHT={width * height} != POINTS={points}")
    viewpoint = [float(v) for v in header.get("VIEWPOINT", _DEFAULT_VIEWPOINT)]
    if len(viewpoint) != 7:
        raise PcdError("PCD header: VIEWPOINT needs 7 values")
    data = header["DATA"][0].lower() if header["DATA"] else ""
    if data not in ("ascii", "binary", "binary_compressed"):
        raise PcdError(f"PCD header: unknown DATA {data!r}")
    return dict(names=names, sizes=sizes, types=types, counts=counts, width=width,
                height=height, points=points, viewpoint=viewpoint, data=data)


def _record_dtype(h: dict) -> np.dtype:
    """A packed structured dtype of one point record (binary layout)."""
    names, formats = [], []
    for i, (name, t, s, c) in enumerate(zip(h["names"], h["types"], h["sizes"], h["counts"])):
        # Padding fields ("_") may repeat; give them unique private names.
        names.append(name if name != "_" else f"__pad{i}")
        base = _PCD_TO_NUMPY[(t, s)]
        formats.append(base if c == 1 else (base, (c,)))
    return np.dtype({"names": names, "formats": formats})


def _read_ascii(body: bytes, h: dict) -> dict:
    n = h["points"]
    total = sum(h["counts"])
    wide_ints = any(t in "IU" and s == 8 for t, s in zip(h["types"], h["sizes"]))
    if not wide_ints:
        # Fast path: numpy's C text parser (handles nan/inf); float64 holds
        # every value of the other types exactly.
        values = np.fromstring(body.decode("ascii", errors="replace"), dtype=np.float64, sep=" ") \
            if body.strip() else np.empty(0)
        if values.size < n * total:
            raise PcdError(f"ascii PCD: expected {n * total} values, found {values.size}")
        table = values[: n * total].reshape(n, total)
    else:
        tokens = body.split()
        if len(tokens) < n * total:
            raise PcdError(f"ascii PCD: expected {n * total} values, found {len(tokens)}")
        table = np.array(tokens[: n * total], dtype=bytes).reshape(n, total)
    out, col = {}, 0
    for name, t, s, c in zip(h["names"], h["types"], h["sizes"], h["counts"]):
        cols = table[:, col:col + c]
        col += c
        if name == "_":
            continue
        dt = np.dtype(_PCD_TO_NUMPY[(t, s)])
        if cols.dtype.kind == "f":
            arr = cols.astype(dt)
        elif t == "F":
            arr = cols.astype(np.float64).astype(dt)
        else:
            try:
                arr = cols.astype(np.int64 if t == "I" else np.uint64).astype(dt)
            except ValueError:  # integers written as "12.0" by some tools
                arr = cols.astype(np.float64).astype(dt)
        out[name] = arr[:, 0].copy() if c == 1 else arr.copy()
    return out


def _read_binary(body: bytes, h: dict) -> dict:
    dt = _record_dtype(h)
    need = dt.itemsize * h["points"]
    if len(body) < need:
        raise PcdError(f"binary PCD: expected {need} data bytes, found {len(body)}")
    rec = np.frombuffer(body, dtype=dt, count=h["points"])
    return {name: np.ascontiguousarray(rec[name]) for name in h["names"] if name != "_"}


def _read_binary_compressed(body: bytes, h: dict) -> dict:
    n = h["points"]
    if len(body) < 8:
        raise PcdError("binary_compressed PCD: missing size words")
    compressed_size, uncompressed_size = struct.unpack("<II", body[:8])
    if len(body) < 8 + compressed_size:
        raise PcdError("binary_compressed PCD: truncated compressed data")
    expected = n * sum(s * c for s, c in zip(h["sizes"], h["counts"]))
    if uncompressed_size != expected:
        raise PcdError(f"binary_compressed PCD: uncompressed size {uncompressed_size} "
                       f"!= {expected} expected from the header")
    if expected == 0:
        raw = b""
    else:
        try:
            raw = lzf.decompress(body[8:8 + compressed_size], uncompressed_size)
        except Exception as exc:  # lzf raises a bare error on corrupt data
            raise PcdError(f"binary_compressed PCD: LZF decompression failed: {exc}") from exc
        if raw is None or len(raw) != uncompressed_size:
            raise PcdError("binary_compressed PCD: LZF decompressed to a wrong size")
    out, offset = {}, 0
    for name, t, s, c in zip(h["names"], h["types"], h["sizes"], h["counts"]):
        nbytes = n * s * c
        # PCL stores each field for all points in turn, point-major within the field.
        if name != "_":
            arr = np.frombuffer(raw, dtype=_PCD_TO_NUMPY[(t, s)], count=n * c, offset=offset)
            out[name] = arr.copy() if c == 1 else arr.reshape(n, c).copy()
        offset += nbytes
    return out


def read_pcd(path: PathLike) -> PcdCloud:
    """Read a PCD file (ascii, binary or binary_compressed).

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    cloud : PcdCloud
        ``points`` float32 (N, 3), ``colors`` uint8 (N, 3) or None,
        ``normals`` float32 (N, 3) or None, every field in ``fields``.

    Raises
    ------
    PcdError
        When the header or data is malformed or truncated.
    """
    with open(path, "rb") as f:
        h = _parse_header(f)
        body = f.read()
    reader = {"ascii": _read_ascii, "binary": _read_binary,
              "binary_compressed": _read_binary_compressed}[h["data"]]
    fields = reader(body, h)
    return _cloud_from_fields(fields, h["width"], h["height"], h["viewpoint"])


def _cloud_from_fields(fields: dict, width: int, height: int, viewpoint) -> PcdCloud:
    points = normals = colors = None
    if all(k in fields for k in _XYZ):
        points = np.stack([fields[k] for k in _XYZ], axis=1).astype(np.float32)
    if all(k in fields for k in _NORMALS):
        normals = np.stack([fields[k] for k in _NORMALS], axis=1).astype(np.float32)
    for k in _COLOR_NAMES:
        if k in fields and fields[k].ndim == 1 and fields[k].dtype.itemsize == 4:
            colors = unpack_rgb(fields[k])
            break
    return PcdCloud(points=points, colors=colors, normals=normals, fields=fields,
                    width=width, height=height, viewpoint=np.asarray(viewpoint, float))


# --------------------------------------------------------------------------- writing

def _columns_for_writing(cloud: PcdCloud) -> list:
    """(name, array (N,) or (N, C)) in file order."""
    n = len(cloud)
    cols = []
    if cloud.points is not None:
        p = np.asarray(cloud.points, dtype=np.float32).reshape(n, 3)
        cols += [(k, p[:, i]) for i, k in enumerate(_XYZ)]
    if cloud.colors is not None:
        c = np.asarray(cloud.colors).reshape(n, 3)
        name, alpha = "rgb", 255
        for k in _COLOR_NAMES:
            if k in cloud.fields and cloud.fields[k].shape == (n,):
                name = k
                alpha = (np.ascontiguousarray(cloud.fields[k]).view("<u4") >> 24) \
                    if cloud.fields[k].dtype.itemsize == 4 else 255
                break
        # Written as uint32, which PCL accepts for "rgb" too: unlike the float
        # form it survives the ascii encoding (0xFF...... is a NaN as float).
        cols.append((name, pack_rgb(c, alpha).astype("<u4")))
    if cloud.normals is not None:
        nr = np.asarray(cloud.normals, dtype=np.float32).reshape(n, 3)
        cols += [(k, nr[:, i]) for i, k in enumerate(_NORMALS)]
    generated = set(_XYZ if cloud.points is not None else ()) | \
        set(_NORMALS if cloud.normals is not None else ()) | \
        set(_COLOR_NAMES if cloud.colors is not None else ())
    for k, v in cloud.fields.items():
        if k in generated or k == "_":
            continue
        v = np.asarray(v)
        if v.shape[0] != n or v.ndim not in (1, 2):
            raise PcdError(f"field {k!r} has shape {v.shape}, expected ({n},) or ({n}, C)")
        if v.dtype == np.bool_:
            v = v.astype(np.uint8)
        if v.dtype.newbyteorder("<") not in _NUMPY_TO_PCD:
            raise PcdError(f"field {k!r} has unsupported dtype {v.dtype}")
        cols.append((k, v.astype(v.dtype.newbyteorder("<"), copy=False)))
    return cols


def _format_ascii(arr: np.ndarray) -> str:
    if arr.dtype.kind == "f":
        # Shortest repr that round-trips exactly (9/17 significant digits).
        return "%.9g" if arr.dtype.itemsize == 4 else "%.17g"
    return "%d"


def write_pcd(path: PathLike, cloud: PcdCloud, fmt: str = "binary_compressed") -> None:
    """Write a cloud as a PCD v0.7 file.

    Parameters
    ----------
    path : str or path-like
    cloud : PcdCloud
        Fields written in this order: x y z, rgb|rgba (uint32), normal_x
        normal_y normal_z, then the other entries of ``cloud.fields``.
    fmt : {"binary_compressed", "binary", "ascii"}
    """
    if fmt not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"fmt must be ascii, binary or binary_compressed, not {fmt!r}")
    n = len(cloud)
    width, height = int(cloud.width), int(cloud.height)
    if width * height != n:
        width, height = n, 1
    cols = _columns_for_writing(cloud)
    names, sizes, types, counts = [], [], [], []
    for name, arr in cols:
        t, s = _NUMPY_TO_PCD[arr.dtype.newbyteorder("<")]
        names.append(name)
        sizes.append(str(s))
        types.append(t)
        counts.append(str(1 if arr.ndim == 1 else arr.shape[1]))
    vp = " ".join(str(int(v)) if float(v).is_integer() else repr(float(v)) for v in cloud.viewpoint)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\n"
        f"FIELDS {' '.join(names)}\n"
        f"SIZE {' '.join(sizes)}\n"
        f"TYPE {' '.join(types)}\n"
        f"COUNT {' '.join(counts)}\n"
        f"WIDTH {width}\n"
        f"HEIGHT {height}\n"
        f"VIEWPOINT {vp}\n"
        f"POINTS {n}\n"
        f"DATA {fmt}\n"
    ).encode("ascii")
    path = Path(path)
    with open(path, "wb") as f:
        f.write(header)
        if fmt == "ascii":
            flat = [a.reshape(n, 1) if a.ndim == 1 else a for _, a in cols]
            fmts = []
            for a in flat:
                fmts += [_format_ascii(a)] * a.shape[1]
            if n:
                # One object table keeps every column's own exact type.
                table = np.empty((n, sum(a.shape[1] for a in flat)), dtype=object)
                j = 0
                for a in flat:
                    table[:, j:j + a.shape[1]] = a.astype(object) if a.dtype.kind != "f" \
                        else a
                    j += a.shape[1]
                line_fmt = " ".join(fmts) + "\n"
                for row in table:
                    f.write((line_fmt % tuple(row)).encode("ascii"))
        elif fmt == "binary":
            dt = np.dtype({"names": [c[0] for c in cols],
                           "formats": [a.dtype if a.ndim == 1 else (a.dtype, (a.shape[1],))
                                       for _, a in cols]})
            rec = np.empty(n, dtype=dt)
            for name, a in cols:
                rec[name] = a
            f.write(rec.tobytes())
        else:
            raw = b"".join(np.ascontiguousarray(a).tobytes() for _, a in cols)
            if raw:
                # LZF's worst case grows the input by about 1/32; leave room so
                # incompressible data never fails.
                comp = lzf.compress(raw, len(raw) + len(raw) // 16 + 64)
            else:
                comp = b""
            f.write(struct.pack("<II", len(comp), len(raw)))
            f.write(comp)
