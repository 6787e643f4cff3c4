"""The on-disk cache of convex hulls, so that a robot's hulls are computed once per mesh file.

A hull is stored as ``<key>.npz`` in ``hulls/`` of :func:`cache_dir`: its vertices, its triangles,
coal's binary archive of the hull and a SHA-256 of all three. The key is the SHA-256 of the mesh
file's bytes, the scale and :data:`HULL_VERSION`: a changed mesh file has a new key (the old
entry is never read again), and changing :func:`apf3d.geometry.meshes.convex_hull` means bumping
:data:`HULL_VERSION`. An entry
that cannot be read, has the wrong arrays, or whose checksum or inputs do not match is rebuilt
and rewritten (atomically: a temporary file, then ``os.replace``); a cache folder that cannot be
written is skipped, never an error.

A hull read from the cache is coal's own archive of the hull qhull returned (points in the same
order, triangles, neighbours, normals), checked against the stored vertices and triangles: the
planner's paths are bit-identical either way.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

import coal
import numpy as np

from apf3d.geometry import meshes

#: Version of the hull code; part of every key (bump it when ``convex_hull`` changes).
HULL_VERSION = 1
#: Environment variable that overrides the cache folder.
CACHE_ENV = "APF3D_CACHE_DIR"


def cache_dir() -> Path:
    """``$APF3D_CACHE_DIR``, else ``$XDG_CACHE_HOME/apf3d``, else ``~/.cache/apf3d``."""
    override = os.environ.get(CACHE_ENV)
    if override:
        return Path(override)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "apf3d"


#: SHA-256 of a file's bytes by (path, size, mtime in ns), within one process: a load hashes
#: each mesh once although the hulls' and the self pairs' keys both need it.
_FILE_DIGESTS: dict[tuple[str, int, int], hashlib._Hash] = {}


def _file_sha256(path: str | os.PathLike[str]) -> hashlib._Hash:
    """A SHA-256 fed with the file's bytes (a copy of one memoised in the process while the
    file's size and mtime hold)."""
    stat = os.stat(path)
    memo = (os.fspath(path), stat.st_size, stat.st_mtime_ns)
    digest = _FILE_DIGESTS.get(memo)
    if digest is None:
        digest = _FILE_DIGESTS[memo] = hashlib.sha256(Path(path).read_bytes())
    return digest.copy()


def hull_key(mesh_file: str | os.PathLike[str], scale: np.ndarray) -> str:
    """SHA-256 (hex) of the mesh file's bytes, the scale and :data:`HULL_VERSION`."""
    digest = _file_sha256(mesh_file)
    digest.update(np.ascontiguousarray(np.asarray(scale, dtype="<f8").ravel()).tobytes())
    digest.update(f"hull-v{HULL_VERSION}".encode())
    return digest.hexdigest()


def cached_hull(shape: coal.BVHModelBase | Callable[[], coal.BVHModelBase],
                mesh_file: str | os.PathLike[str], scale: np.ndarray) -> coal.ConvexBase:
    """The convex hull of ``shape`` (the mesh of ``mesh_file`` at ``scale``), from the cache
    when a valid entry exists, else computed by :func:`apf3d.geometry.meshes.convex_hull` and
    stored. ``shape`` may be a function that loads the mesh: it is only called on a miss, so a
    cached hull costs reading the file's bytes (for the key), never parsing the mesh."""
    key = hull_key(mesh_file, scale)
    entry = cache_dir() / "hulls" / f"{key}.npz"
    cached = _read(entry, key)
    if cached is not None:
        return cached
    hull = meshes.convex_hull(shape if isinstance(shape, coal.BVHModelBase) else shape())
    _write(entry, key, hull)
    return hull


def _arrays(hull: coal.ConvexBase) -> tuple[np.ndarray, np.ndarray]:
    points = np.asarray(hull.points(), dtype=float).reshape(-1, 3).copy()
    triangles = np.array([[int(t[k]) for k in range(3)] for t in
                          (hull.polygons(i) for i in range(hull.num_polygons))],
                         dtype=np.int64).reshape(-1, 3)
    return points, triangles


def _checksum(key: str, points: np.ndarray, triangles: np.ndarray, archive: np.ndarray) -> str:
    digest = hashlib.sha256(key.encode())
    digest.update(np.ascontiguousarray(points, dtype="<f8").tobytes())
    digest.update(np.ascontiguousarray(triangles, dtype="<i8").tobytes())
    digest.update(np.ascontiguousarray(archive, dtype=np.uint8).tobytes())
    return digest.hexdigest()


def _read(entry: Path, key: str) -> coal.Convex | None:
    """The entry's hull, or None when it is missing or not valid."""
    if not entry.is_file():
        return None
    try:
        with np.load(entry, allow_pickle=False) as data:
            points, triangles, archive = data["points"], data["triangles"], data["archive"]
            stored_key, checksum = str(data["key"]), str(data["checksum"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if not _valid_arrays(points, triangles) or archive.dtype != np.uint8 or \
            stored_key != key or checksum != _checksum(key, points, triangles, archive):
        return None
    hull = _from_archive(archive)
    if hull is None or hull.num_polygons != len(triangles) or \
            not np.array_equal(np.asarray(hull.points()).reshape(-1, 3), points):
        return None
    return hull


def _valid_arrays(points: np.ndarray, triangles: np.ndarray) -> bool:
    if points.dtype != np.float64 or points.ndim != 2 or points.shape[1] != 3 or \
            len(points) == 0 or not np.all(np.isfinite(points)):
        return False
    return bool(triangles.dtype == np.int64 and triangles.ndim == 2 and triangles.shape[1] == 3
                and len(triangles) > 0 and triangles.min() >= 0
                and triangles.max() < len(points))


def _from_archive(archive: np.ndarray) -> coal.Convex | None:
    """A hull from coal's binary archive (written to a temporary file: coal reads files)."""
    fd, tmp = tempfile.mkstemp(prefix="apf3d-hull-", suffix=".bin")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(archive.tobytes())
        hull = coal.Convex()
        hull.loadFromBinary(tmp)
        return hull
    except (OSError, RuntimeError, ValueError):
        return None
    finally:
        os.unlink(tmp)


def _to_archive(hull: coal.ConvexBase) -> np.ndarray:
    fd, tmp = tempfile.mkstemp(prefix="apf3d-hull-", suffix=".bin")
    os.close(fd)
    try:
        hull.saveToBinary(tmp)
        return np.frombuffer(Path(tmp).read_bytes(), dtype=np.uint8)
    finally:
        os.unlink(tmp)


def _write(entry: Path, key: str, hull: coal.ConvexBase) -> None:
    """Store an entry atomically; an unwritable cache folder is skipped."""
    try:
        points, triangles = _arrays(hull)
        archive = _to_archive(hull)
        entry.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=entry.parent, prefix=".tmp-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, points=points, triangles=triangles, archive=archive,
                         key=np.array(key),
                         checksum=np.array(_checksum(key, points, triangles, archive)))
            os.replace(tmp, entry)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except (OSError, RuntimeError):
        return


# ---------------------------------------------------------------------- other cached arrays
def load_array(kind: str, key: str) -> np.ndarray | None:
    """An int64 array stored by :func:`store_array` under ``kind/key.npz``, or None when it is
    missing or does not match its checksum."""
    entry = cache_dir() / kind / f"{key}.npz"
    if not entry.is_file():
        return None
    try:
        with np.load(entry, allow_pickle=False) as data:
            values, checksum = data["values"], str(data["checksum"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if values.dtype != np.int64 or checksum != _array_checksum(key, values):
        return None
    return values


def store_array(kind: str, key: str, values: np.ndarray) -> None:
    """Store an int64 array under ``kind/key.npz`` atomically (skipped if not writable)."""
    entry = cache_dir() / kind / f"{key}.npz"
    values = np.ascontiguousarray(values, dtype=np.int64)
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=entry.parent, prefix=".tmp-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, values=values, checksum=np.array(_array_checksum(key, values)))
            os.replace(tmp, entry)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:
        return


def _array_checksum(key: str, values: np.ndarray) -> str:
    digest = hashlib.sha256(key.encode())
    digest.update(repr(values.shape).encode())
    digest.update(np.ascontiguousarray(values, dtype="<i8").tobytes())
    return digest.hexdigest()
