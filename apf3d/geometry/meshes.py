"""Mesh files and convex hulls, checked before assimp and qhull see them.

coal loads meshes with assimp and builds convex hulls with qhull, and neither is safe on
arbitrary input:

* assimp trusts the element counts of a file's header: a 60-byte PLY claiming 1e11 vertices
  makes it spin for minutes or allocate gigabytes. :func:`check_mesh_file` compares the counts
  of PLY (ascii and binary), OFF and binary STL headers with the size of the file first.
* qhull (``buildConvexHull(True, "Qt")``) segfaults on flat vertex sets (a single quad: a wall, a
  table top) and on sets thinner than about 1e-9 of their extent. :func:`convex_hull` thickens
  such sets to :func:`min_thickness` along their thin directions (the hull of a flat wall is a
  slab 1e-5 of its size thick; the exact mesh is left as it is) and refuses vertices that are
  not finite or lie beyond :data:`MAX_VERTEX_COORDINATE`.
"""

from __future__ import annotations

import itertools
import os
import struct

import coal
import numpy as np

from apf3d.exceptions import InvalidParameter

#: Largest |coordinate| (m) of a (scaled) mesh vertex in the mesh's own frame.
MAX_VERTEX_COORDINATE = 1e6
#: A convex hull is at least this thick (m) in every direction ...
MIN_HULL_THICKNESS = 1e-6
#: ... and at least this fraction of its largest extent (qhull fails below ~1e-9).
MIN_RELATIVE_HULL_THICKNESS = 1e-5

_HEAD_BYTES = 1 << 16  # a PLY or OFF header must end within the first 64 KiB
_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
              "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4,
              "float32": 4, "double": 8, "float64": 8}


# ---------------------------------------------------------------------- file headers
def check_mesh_file(path: str | os.PathLike[str]) -> None:
    """Check that the element counts in a mesh file's header fit in the file.

    PLY (ascii and binary) and OFF files are recognised by their content, binary STL files by
    their ``.stl`` extension; other files are left to the loader.

    Raises:
        InvalidParameter: a count the file cannot hold, or a malformed PLY header (the message
            is the reason, without the file name).
        OSError: the file cannot be read.
    """
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = fh.read(_HEAD_BYTES)
    start = head.lstrip()
    if start[:3] == b"ply":
        _check_ply(head, size)
    elif start[:3] == b"OFF" or start[:4] in (b"COFF", b"NOFF"):
        _check_off(head, size)
    elif os.fspath(path).lower().endswith(".stl"):
        _check_binary_stl(head, size)


def _check_ply(head: bytes, size: int) -> None:
    end = head.find(b"end_header")
    if end < 0:
        raise InvalidParameter(f"PLY header has no end_header in its first {_HEAD_BYTES} bytes")
    newline = head.find(b"\n", end)
    data_bytes = size - (newline + 1 if newline >= 0 else len(head))
    lines = head[:end].decode("latin-1").splitlines()
    fmt = ""
    elements: list[tuple[str, int, list[int]]] = []  # name, count, byte size of each property
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            if not words[2].isdigit():
                raise InvalidParameter(f"PLY element {words[1]!r} has count {words[2]!r}")
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            kind = words[2] if words[1] == "list" and len(words) == 5 else words[1]
            if kind not in _PLY_SIZES:
                raise InvalidParameter(f"PLY property of unknown type {kind!r}")
            elements[-1][2].append(_PLY_SIZES[kind])  # a list holds at least its count
        else:
            raise InvalidParameter(f"malformed PLY header line {line.strip()!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InvalidParameter(f"PLY header has an unknown format {fmt!r}")
    need = 0
    for name, count, props in elements:
        # ascii: every property takes a digit and a separator; binary: its size
        each = 2 * len(props) if fmt == "ascii" else sum(props)
        need += count * max(1, each)
        if need > data_bytes:
            raise InvalidParameter(f"PLY header claims {count} {name} elements, more than the "
                                   f"{max(data_bytes, 0)} bytes after its header can hold")


def _check_off(head: bytes, size: int) -> None:
    words: list[str] = []
    for line in head.decode("latin-1").splitlines():
        words += line.split("#")[0].split()
        if len(words) >= 4:
            break
    counts = words[1:3]
    if len(counts) < 2 or not all(w.isdigit() for w in counts):
        return  # not an OFF header the loader understands: let it say so
    vertices, faces = int(counts[0]), int(counts[1])
    # a vertex is three numbers ("0 0 0\n", 6 bytes), a face at least its count ("0\n")
    if 6 * vertices + 2 * faces > size:
        raise InvalidParameter(f"OFF header claims {vertices} vertices and {faces} faces, more "
                               f"than the {size} bytes of the file can hold")


def _check_binary_stl(head: bytes, size: int) -> None:
    if head.lstrip()[:5] == b"solid" and head.isascii():
        return  # ascii STL: no counts
    if size < 84:
        raise InvalidParameter(f"a binary STL has an 84-byte header, the file has {size} bytes")
    (count,) = struct.unpack("<I", head[80:84])
    if 84 + 50 * count > size:
        raise InvalidParameter(f"binary STL header claims {count} triangles "
                               f"({84 + 50 * count} bytes), the file has {size} bytes")


# ---------------------------------------------------------------------- vertices and hulls
def principal_extents(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Extents (m) of the vertices along their principal axes, largest first, and the axes
    (rows of a 3x3 orthonormal matrix)."""
    centred = vertices - vertices.mean(axis=0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    extents = np.ptp(centred @ axes.T, axis=0)
    order = np.argsort(-extents, kind="stable")
    return extents[order], axes[order]


def min_thickness(extents: np.ndarray) -> float:
    """The thickness (m) a hull of vertices with these principal extents gets at least."""
    return max(MIN_HULL_THICKNESS, MIN_RELATIVE_HULL_THICKNESS * float(np.max(extents)))


def check_vertices(vertices: np.ndarray) -> None:
    """Raise :class:`InvalidParameter` unless the vertices are finite and within
    :data:`MAX_VERTEX_COORDINATE` (qhull and coal's bounding volumes fail beyond)."""
    if vertices.size == 0:
        raise InvalidParameter("mesh has no vertices")
    if not np.all(np.isfinite(vertices)):
        raise InvalidParameter("mesh has non-finite vertices")
    far = float(np.max(np.abs(vertices)))
    if far > MAX_VERTEX_COORDINATE:
        raise InvalidParameter(f"mesh has a vertex coordinate of {far:.3g} m (scaled), beyond "
                               f"{MAX_VERTEX_COORDINATE:.0e} m")


def convex_hull(shape: coal.BVHModelBase) -> coal.ConvexBase:
    """The convex hull of a mesh (qhull ``Qt``); flat or thin vertex sets are thickened to
    :func:`min_thickness` along their thin principal axes first (qhull crashes on them).

    Raises:
        InvalidParameter: the vertices are not finite or too far (see :func:`check_vertices`).
    """
    vertices = np.asarray(shape.vertices(), dtype=float).reshape(-1, 3)
    check_vertices(vertices)
    extents, axes = principal_extents(vertices)
    thickness = min_thickness(extents)
    thin = [axes[k] for k in range(3) if extents[k] < thickness]
    if not thin and len(vertices) >= 4:
        shape.buildConvexHull(True, "Qt")
        return shape.convex
    offsets = [sum((s * 0.5 * thickness * a for s, a in zip(signs, thin, strict=True)),
                   np.zeros(3)) for signs in itertools.product((-1.0, 1.0), repeat=len(thin))]
    points = np.vstack([vertices + o for o in offsets])
    cloud = coal.BVHModelOBBRSS()
    cloud.beginModel(0, len(points))
    cloud.addVertices(points)
    cloud.endModel()
    cloud.buildConvexHull(True, "Qt")
    return cloud.convex
