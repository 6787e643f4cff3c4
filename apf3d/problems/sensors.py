"""Obstacles from sensors: point-cloud files, depth images and their projection to world points.

Readers (every error is a :class:`~apf3d.exceptions.SceneError` naming the file, the part of the
file at fault and the reason):

* :func:`read_points`: PLY (``ascii``, ``binary_little_endian`` and ``binary_big_endian``;
  ``x y z`` of any numeric type, other vertex properties skipped; exactly one ``vertex``
  element, which must come first, other elements may follow it), PCD (``DATA ascii`` and
  ``binary``; ``FIELDS x y z`` plus any others, ``SIZE``/``TYPE``/``COUNT``; ``binary_compressed``
  is refused) and NPY arrays of shape (N, 3). Binary data are read with ``np.memmap`` and a
  structured dtype (no copy but the final (N, 3) float64 array): 100k points take a few ms.
* :func:`read_depth`: a 16-bit grayscale PNG in millimetres (0 = no reading) decoded by the
  minimal decoder here (bit depth 16, colour type 0, not interlaced, the five filter types; any
  other PNG is refused by name), or an NPY array of float metres.

Limits: a file declaring more than :data:`MAX_POINTS` points (50 million, 1.2 GB as float64) or
a depth image of more than :data:`MAX_PIXELS` pixels is refused before anything is read, with the
declared size in the message.

Geometry:

* :func:`depth_to_points`: pixels to world points. Camera convention: the **optical frame** of
  ROS cameras (x right, y down, z forward along the optical axis); pixel (u, v) is column u,
  row v, and the depth value is z (not the ray length): ``x = (u - cx) z / fx``,
  ``y = (v - cy) z / fy``. ``camera_pose`` is the optical frame's position and unit quaternion
  (x, y, z, w) in the world.
* :func:`transform_points`, :func:`remove_points_near` (the generic self-filter: drops points
  within radius + margin of any of a set of spheres and capsules; the robot-specific part feeds
  it the robot's bounding spheres/capsules as plain arrays).

Writers: :func:`write_points` (PLY binary little endian float32, or NPY float64) and
:func:`write_depth_png` (the PNG format :func:`read_depth` reads; any filter type).

The geometry functions live in :mod:`apf3d.geometry.camera` and are re-exported here.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from apf3d.exceptions import InvalidParameter, SceneError
from apf3d.geometry.camera import (  # the camera geometry lives in geometry/ (Obstacle uses it)
    depth_to_points as depth_to_points,
)
from apf3d.geometry.camera import points_array
from apf3d.geometry.camera import quaternion_matrix as quaternion_matrix
from apf3d.geometry.camera import remove_points_near as remove_points_near
from apf3d.geometry.camera import transform_points as transform_points

#: The largest number of points a file may declare (50 million: 1.2 GB as float64 (N, 3)).
MAX_POINTS = 50_000_000
#: The largest depth image (pixels) :func:`read_depth` decodes (64 Mpx).
MAX_PIXELS = 1 << 26
#: Extensions :func:`read_points` reads.
POINT_FORMATS = (".ply", ".pcd", ".npy")
#: Extensions :func:`read_depth` reads.
DEPTH_FORMATS = (".png", ".npy")

PathLike = str | os.PathLike[str]

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------------------ point files

def _existing_file(path: PathLike, formats: Sequence[str], what: str) -> tuple[Path, str]:
    """``path`` and its lower-case extension, once the format is known and the file exists."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in formats:
        raise SceneError(str(p), None, f"unknown {what} format {ext or '(no extension)'!r};"
                         f" supported: {', '.join(formats)}")
    if not p.is_file():
        raise SceneError(str(p), None, "no such file")
    return p, ext


def read_points(path: PathLike, drop_nonfinite: bool = False) -> np.ndarray:
    """The points of a PLY, PCD or NPY file as an (N, 3) float64 array (m).

    Args:
        path: the file; the format comes from the extension (``.ply``, ``.pcd``, ``.npy``).
        drop_nonfinite: drop points with a NaN or infinite coordinate (organized PCD clouds
            mark missing readings so) instead of refusing the file.

    Raises:
        SceneError: unknown format, unreadable or inconsistent header, a header that declares
            more (or, for binary data, fewer) bytes than the file has, more than
            :data:`MAX_POINTS` points, no points, or non-finite points.
    """
    p, ext = _existing_file(path, POINT_FORMATS, "point-cloud")
    if ext == ".ply":
        pts = _read_ply(p)
    elif ext == ".pcd":
        pts = _read_pcd(p)
    else:
        pts = _read_npy_points(p)
    return _finish_points(str(p), pts, drop_nonfinite)


def _finish_points(file: str, pts: np.ndarray, drop_nonfinite: bool) -> np.ndarray:
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        if not drop_nonfinite:
            bad = int((~finite).sum())
            first = int(np.flatnonzero(~finite)[0])
            raise SceneError(file, "points", f"{bad} of {len(pts)} points are NaN or infinite "
                             f"(first: point {first}); pass drop_nonfinite=True to drop them")
        pts = pts[finite]
    if len(pts) == 0:
        raise SceneError(file, "points", "the cloud is empty")
    return pts


def _check_count(file: str, key: str, n: int) -> None:
    if n < 0:
        raise SceneError(file, key, f"negative point count {n}")
    if n > MAX_POINTS:
        raise SceneError(file, key, f"{n} points declared ({n * 24 / 1e9:.1f} GB as float64); "
                         f"the limit is {MAX_POINTS}: downsample the cloud first")



def _mapped_xyz(p: Path, file: str, dtype: np.dtype, offset: int, n: int) -> np.ndarray:
    """The x, y, z of ``n`` binary records of ``dtype`` from ``offset``, read through a memmap."""
    if n == 0:
        return np.empty((0, 3))
    data = np.memmap(p, dtype=dtype, mode="r", offset=offset, shape=(n,))
    try:
        return _xyz(file, data)
    finally:
        del data


def _xyz(file: str, data: np.ndarray) -> np.ndarray:
    """(N, 3) float64 from a structured array with fields x, y, z."""
    out = np.empty((len(data), 3))
    for k, name in enumerate("xyz"):
        out[:, k] = data[name]
    return out


def _read_header(file: str, raw: bytes, end: bytes, limit: int = 1 << 16) -> tuple[list[str], int]:
    """Header lines up to and including the line that starts with ``end``, and the offset of
    the first byte after it."""
    pos, lines = 0, []
    while True:
        nl = raw.find(b"\n", pos)
        if nl < 0 or nl > limit:
            raise SceneError(file, "header", f"no {end.decode()!r} line in the header")
        line = raw[pos:nl].rstrip(b"\r").decode("ascii", errors="replace").strip()
        pos = nl + 1
        lines.append(line)
        if line.split(" ")[0].encode() == end:
            return lines, pos


def _read_ply(p: Path) -> np.ndarray:
    file = str(p)
    with open(p, "rb") as fh:
        head = fh.read(1 << 16)
    if not head.startswith(b"ply"):
        raise SceneError(file, "header", "not a PLY file (no 'ply' magic)")
    lines, offset = _read_header(file, head, b"end_header")
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str | None]]]] = []
    for line in lines[1:-1]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) < 2:
                raise SceneError(file, "format", "missing format name")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].lstrip("-").isdigit():
                raise SceneError(file, "element", f"malformed line {line!r}")
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not elements:
                raise SceneError(file, "property", "a property before any element")
            if len(words) >= 2 and words[1] == "list":
                elements[-1][2].append((words[-1], None))
            elif len(words) == 3:
                if words[1] not in _PLY_TYPES:
                    raise SceneError(file, "property", f"unknown type {words[1]!r} in {line!r}")
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise SceneError(file, "property", f"malformed line {line!r}")
        else:
            raise SceneError(file, "header", f"unknown header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise SceneError(file, "format", f"unsupported PLY format {fmt!r}; supported: ascii, "
                         "binary_little_endian, binary_big_endian")
    vertices = [e for e in elements if e[0] == "vertex"]
    if len(vertices) != 1:
        raise SceneError(file, "element vertex", f"exactly one vertex element is required, "
                         f"found {len(vertices)}")
    if elements[0][0] != "vertex":
        raise SceneError(file, "element vertex", "the vertex element must be the first element")
    _, n, props = elements[0]
    _check_count(file, "element vertex", n)
    names = [name for name, _ in props]
    for axis in "xyz":
        if names.count(axis) != 1:
            raise SceneError(file, "element vertex", f"needs exactly one property {axis!r}, "
                             f"has {names.count(axis)}")
    if any(t is None for _, t in props):
        raise SceneError(file, "element vertex", "list properties in the vertex element are "
                         "not supported")
    if fmt == "ascii":
        return _ply_ascii(file, p, offset, n, names, len(elements) > 1)
    order = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(_unique(name, k), order + str(t)) for k, (name, t) in enumerate(props)])
    size = p.stat().st_size
    need = offset + n * dtype.itemsize
    if size < need:
        raise SceneError(file, "element vertex", f"the header declares {n} vertices "
                         f"({n * dtype.itemsize} bytes) but the file has only {size - offset} "
                         "bytes of data")
    rest = _fixed_size(elements[1:], order)
    if rest is not None and size != need + rest:
        raise SceneError(file, "element vertex", f"the file has {size - need - rest} bytes more "
                         "than the header declares")
    return _mapped_xyz(p, file, dtype, offset, n)


def _unique(name: str, k: int) -> str:
    return name if name in ("x", "y", "z") else f"_{k}_{name}"


def _fixed_size(elements: list[tuple[str, int, list[tuple[str, str | None]]]], order: str
                ) -> int | None:
    """Bytes of binary elements without list properties (None if some have lists)."""
    total = 0
    for _, n, props in elements:
        if any(t is None for _, t in props):
            return None
        total += n * sum(np.dtype(order + str(t)).itemsize for _, t in props)
    return total


def _ascii_table(file: str, key: str, body: bytes, n: int, n_cols: int, exact: bool
                 ) -> np.ndarray:
    """The first ``n`` rows of ``n_cols`` numbers of an ascii body (``exact``: and nothing
    but blank lines after them)."""
    if exact:
        rows = [r for r in body.split(b"\n") if r.strip()]
        if len(rows) != n:
            raise SceneError(file, key, f"the header declares {n} rows but the file has "
                             f"{len(rows)}")
    else:
        rows = body.split(b"\n", n)[:n]
        if len(rows) < n or not all(r.strip() for r in rows):
            found = sum(1 for r in rows if r.strip())
            raise SceneError(file, key, f"the header declares {n} rows but the file has "
                             f"only {found} before the next element or a blank line")
    if n == 0:
        return np.empty((0, n_cols))
    tokens = b" ".join(rows).split()
    if len(tokens) != n * n_cols:
        raise SceneError(file, key, f"expected {n_cols} numbers per row ({n * n_cols} in all), "
                         f"found {len(tokens)}")
    try:
        values = np.array(tokens).astype(np.float64)
    except ValueError as exc:
        raise SceneError(file, key, f"not a number: {exc}") from None
    return values.reshape(n, n_cols)


def _ply_ascii(file: str, p: Path, offset: int, n: int, names: list[str], more: bool
               ) -> np.ndarray:
    body = p.read_bytes()[offset:]
    table = _ascii_table(file, "element vertex", body, n, len(names), exact=not more)
    return np.ascontiguousarray(table[:, [names.index(a) for a in "xyz"]])


_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
             "POINTS", "DATA")


def _read_pcd(p: Path) -> np.ndarray:
    file = str(p)
    with open(p, "rb") as fh:
        head = fh.read(1 << 16)
    lines, offset = _read_header(file, head, b"DATA")
    header: dict[str, list[str]] = {}
    for line in lines:
        if not line or line.startswith("#"):
            continue
        words = line.split()
        if words[0] not in _PCD_KEYS:
            raise SceneError(file, words[0], f"unknown PCD header line {line!r}")
        header[words[0]] = words[1:]
    for key in ("FIELDS", "SIZE", "TYPE", "DATA"):
        if key not in header:
            raise SceneError(file, key, "missing from the header")
    fields = header["FIELDS"]
    m = len(fields)
    sizes, types = header["SIZE"], header["TYPE"]
    counts = header.get("COUNT", ["1"] * m)
    if not (len(sizes) == len(types) == len(counts) == m):
        raise SceneError(file, "FIELDS", f"{m} fields but {len(sizes)} SIZE, {len(types)} TYPE "
                         f"and {len(counts)} COUNT entries")
    for axis in "xyz":
        if fields.count(axis) != 1:
            raise SceneError(file, "FIELDS", f"needs exactly one field {axis!r}, has "
                             f"{fields.count(axis)}")
    try:
        n = int(header["POINTS"][0]) if "POINTS" in header else (
            int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0]))
        counts_i = [int(c) for c in counts]
    except (KeyError, IndexError, ValueError):
        raise SceneError(file, "POINTS", "missing or not an integer (POINTS, or WIDTH and "
                         "HEIGHT)") from None
    _check_count(file, "POINTS", n)
    parts = []
    for k, (name, size, kind, count) in enumerate(zip(fields, sizes, types, counts_i,
                                                      strict=True)):
        code = {"F": "f", "I": "i", "U": "u"}.get(kind)
        if code is None or size not in ("1", "2", "4", "8") or (code == "f" and size in "12"):
            raise SceneError(file, "TYPE", f"field {name!r}: unsupported TYPE {kind} SIZE {size}")
        if name in "xyz" and count != 1:
            raise SceneError(file, "COUNT", f"field {name!r} must have COUNT 1, has {count}")
        if count < 1:
            raise SceneError(file, "COUNT", f"field {name!r}: COUNT must be >= 1, has {count}")
        dt = f"<{code}{size}"
        parts.append((_unique(name, k), dt, (count,)) if count > 1 else (_unique(name, k), dt))
    dtype = np.dtype(parts)
    mode = header["DATA"][0] if header["DATA"] else ""
    if mode == "binary_compressed":
        raise SceneError(file, "DATA", "binary_compressed PCD is not supported; convert it to "
                         "binary or ascii (e.g. pcl_convert_pcd_ascii_binary <in> <out> 1)")
    if mode == "ascii":
        n_cols = sum(counts_i)
        body = p.read_bytes()[offset:]
        table = _ascii_table(file, "POINTS", body, n, n_cols, exact=True)
        starts = np.cumsum([0] + counts_i)[:-1]
        return np.ascontiguousarray(table[:, [int(starts[fields.index(a)]) for a in "xyz"]])
    if mode != "binary":
        raise SceneError(file, "DATA", f"unknown DATA {mode!r}; supported: ascii, binary")
    size_f = p.stat().st_size
    need = offset + n * dtype.itemsize
    if size_f != need:
        word = "only" if size_f < need else "more:"
        raise SceneError(file, "POINTS", f"the header declares {n} points ({n * dtype.itemsize} "
                         f"bytes) but the file has {word} {size_f - offset} bytes of data")
    return _mapped_xyz(p, file, dtype, offset, n)


def _read_npy_points(p: Path) -> np.ndarray:
    arr = _load_npy(p)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SceneError(str(p), "shape", f"expected an (N, 3) array, got shape {arr.shape}")
    _check_count(str(p), "shape", arr.shape[0])
    if arr.dtype.kind not in "fiu":
        raise SceneError(str(p), "dtype", f"expected a numeric array, got {arr.dtype}")
    return np.array(arr, dtype=np.float64)


def _load_npy(p: Path) -> np.ndarray:
    try:
        return np.load(p, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise SceneError(str(p), None, f"not a readable NPY file: {exc}") from None


def write_points(path: PathLike, points: np.ndarray) -> None:
    """Write (N, 3) points: ``.ply`` as binary little endian float32 (7 significant digits:
    ~0.1 um at 1 m) or ``.npy`` as float64."""
    p = Path(path)
    pts = points_array(points, "points")
    ext = p.suffix.lower()
    if ext == ".npy":
        np.save(p, pts)
    elif ext == ".ply":
        header = ("ply\nformat binary_little_endian 1.0\ncomment written by apf3d\n"
                  f"element vertex {len(pts)}\nproperty float x\nproperty float y\n"
                  "property float z\nend_header\n").encode()
        with open(p, "wb") as fh:
            fh.write(header)
            fh.write(pts.astype("<f4").tobytes())
    else:
        raise InvalidParameter(f"cannot write points to {ext or '(no extension)'!r}; use .ply "
                               "or .npy")


# ------------------------------------------------------------------------------ depth images
def read_depth(path: PathLike) -> np.ndarray:
    """A depth image as an (H, W) float64 array of metres (0 where there is no reading).

    ``.png``: 16-bit grayscale in millimetres (bit depth 16, colour type 0, not interlaced; the
    five PNG filter types; chunk CRCs checked). ``.npy``: a 2-D float array of metres (or
    uint16 millimetres).
    """
    p, ext = _existing_file(path, DEPTH_FORMATS, "depth-image")
    if ext == ".png":
        return decode_png16(p.read_bytes(), str(p)).astype(np.float64) / 1000.0
    arr = _load_npy(p)
    if arr.ndim != 2:
        raise SceneError(str(p), "shape", f"a depth image must be 2-D, got shape {arr.shape}")
    if arr.dtype == np.uint16:
        return arr.astype(np.float64) / 1000.0
    if arr.dtype.kind != "f":
        raise SceneError(str(p), "dtype", f"expected float metres or uint16 millimetres, got "
                         f"{arr.dtype}")
    return np.array(arr, dtype=np.float64)


def decode_png16(data: bytes, file: str = "<png>") -> np.ndarray:
    """The (H, W) uint16 pixels of a 16-bit grayscale, non-interlaced PNG.

    Rows filtered with None, Sub or Up are reconstructed with numpy; Average and Paeth rows
    with a Python loop (~0.3 us a byte: ~0.2 s for a 640 x 480 image of Paeth rows).
    """
    if not data.startswith(_PNG_SIGNATURE):
        raise SceneError(file, None, "not a PNG file (bad signature)")
    pos = len(_PNG_SIGNATURE)
    ihdr = None
    idat = []
    while True:
        if pos + 8 > len(data):
            raise SceneError(file, "IEND", "the file ends before the IEND chunk")
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if len(body) != length or pos + 12 + length > len(data):
            raise SceneError(file, kind.decode("latin-1"), "chunk truncated")
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        if zlib.crc32(kind + body) != crc:
            raise SceneError(file, kind.decode("latin-1"), "CRC mismatch (corrupt file)")
        pos += 12 + length
        if kind == b"IHDR":
            ihdr = body
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        elif kind == b"PLTE":
            raise SceneError(file, "PLTE", "palette PNGs are not depth images")
    if ihdr is None or len(ihdr) != 13:
        raise SceneError(file, "IHDR", "missing or malformed")
    w, h, depth, colour, comp, filt, interlace = struct.unpack(">IIBBBBB", ihdr)
    if depth != 16 or colour != 0:
        raise SceneError(file, "IHDR", f"bit depth {depth}, colour type {colour}: only 16-bit "
                         "grayscale (bit depth 16, colour type 0) depth images are supported")
    if comp != 0 or filt != 0:
        raise SceneError(file, "IHDR", f"unknown compression {comp} or filter method {filt}")
    if interlace != 0:
        raise SceneError(file, "IHDR", "interlaced (Adam7) PNGs are not supported")
    if w == 0 or h == 0:
        raise SceneError(file, "IHDR", f"empty image {w} x {h}")
    if w * h > MAX_PIXELS:
        raise SceneError(file, "IHDR", f"{w} x {h} pixels; the limit is {MAX_PIXELS}")
    stride = 2 * w
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as exc:
        raise SceneError(file, "IDAT", f"bad zlib data: {exc}") from None
    if len(raw) != h * (stride + 1):
        raise SceneError(file, "IDAT", f"{len(raw)} bytes of image data, expected "
                         f"{h * (stride + 1)} for {w} x {h}")
    rows = np.frombuffer(raw, np.uint8).reshape(h, stride + 1)
    filters = rows[:, 0]
    if filters.max() > 4:
        bad = int(np.flatnonzero(filters > 4)[0])
        raise SceneError(file, "IDAT", f"row {bad}: unknown filter type {int(filters[bad])}")
    out = np.zeros((h + 1, stride), np.uint8)  # row 0 is the zero row before the image
    for r in range(h):
        line, prior, f = rows[r, 1:], out[r], int(filters[r])
        if f == 0:
            out[r + 1] = line
        elif f == 1:
            cur = line.reshape(w, 2)
            out[r + 1] = np.cumsum(cur, axis=0, dtype=np.uint8).ravel()
        elif f == 2:
            out[r + 1] = line + prior
        else:
            out[r + 1] = _unfilter_slow(bytes(line), bytes(prior), f)
    return out[1:].view(">u2").astype(np.uint16)


def _unfilter_slow(line: bytes, prior: bytes, f: int) -> np.ndarray:
    """Average (3) or Paeth (4) reconstruction of one row (2 bytes per pixel)."""
    cur = bytearray(line)
    n = len(cur)
    if f == 3:
        for i in range(n):
            a = cur[i - 2] if i >= 2 else 0
            cur[i] = (cur[i] + ((a + prior[i]) >> 1)) & 0xFF
    else:
        for i in range(n):
            if i >= 2:
                a, c = cur[i - 2], prior[i - 2]
            else:
                a = c = 0
            b = prior[i]
            pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
            pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            cur[i] = (cur[i] + pred) & 0xFF
    return np.frombuffer(bytes(cur), np.uint8)


def encode_png16(pixels: np.ndarray, filter_type: int | Sequence[int] = 2) -> bytes:
    """A 16-bit grayscale PNG of (H, W) uint16 ``pixels``; ``filter_type`` (0 None, 1 Sub,
    2 Up, 3 Average, 4 Paeth) for every row, or one per row."""
    px = np.asarray(pixels)
    if px.ndim != 2 or px.dtype != np.uint16 or px.size == 0:
        raise InvalidParameter(f"expected a non-empty 2-D uint16 array, got {px.dtype} "
                               f"{px.shape}")
    h, w = px.shape
    ftypes = np.broadcast_to(np.asarray(filter_type, dtype=np.int64), (h,))
    if ftypes.min() < 0 or ftypes.max() > 4:
        raise InvalidParameter(f"PNG filter types are 0..4, got {filter_type!r}")
    cur = px.astype(">u2").view(np.uint8).reshape(h, 2 * w).astype(np.int64)
    prior = np.vstack([np.zeros((1, 2 * w), np.int64), cur[:-1]])
    left = np.hstack([np.zeros((h, 2), np.int64), cur[:, :-2]])
    upleft = np.hstack([np.zeros((h, 2), np.int64), prior[:, :-2]])
    pa, pb, pc = (np.abs(prior - upleft), np.abs(left - upleft),
                  np.abs(left + prior - 2 * upleft))
    paeth = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prior, upleft))
    preds = [np.zeros_like(cur), left, prior, (left + prior) >> 1, paeth]
    out = np.empty((h, 2 * w + 1), np.uint8)
    out[:, 0] = ftypes
    for f in range(5):
        rows = ftypes == f
        out[rows, 1:] = (cur[rows] - preds[f][rows]) & 0xFF

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(
            ">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0)
    return (_PNG_SIGNATURE + chunk(b"IHDR", ihdr)
            + chunk(b"IDAT", zlib.compress(out.tobytes(), 6)) + chunk(b"IEND", b""))


def write_depth_png(path: PathLike, depth_m: np.ndarray, filter_type: int | Sequence[int] = 2
                    ) -> None:
    """Write (H, W) depths in metres as a 16-bit PNG of millimetres (rounded to the nearest
    mm; NaN and values <= 0 become 0, "no reading").

    Raises:
        InvalidParameter: not a 2-D array, or a depth beyond 65.535 m.
    """
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise InvalidParameter(f"a depth image must be a non-empty 2-D array, got shape "
                               f"{d.shape}")
    if np.isinf(d).any() or np.nanmax(np.where(np.isnan(d), 0.0, d)) > 65.535:
        raise InvalidParameter("depths must be finite and <= 65.535 m to fit 16-bit "
                               "millimetres")
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    mm = np.rint(d * 1000.0).astype(np.uint16)
    Path(path).write_bytes(encode_png16(mm, filter_type))
