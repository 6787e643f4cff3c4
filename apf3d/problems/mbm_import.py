"""Convert MotionBenchMaker problems from MoveIt YAML into ``problem-set/1`` JSON files.

MotionBenchMaker (Chamzas et al., IEEE RA-L 2022) stores each problem as a pair of YAML files,
``<scene>_<robot>/sceneNNNN.yaml`` (a ``moveit_msgs/PlanningScene``) and ``requestNNNN.yaml``
(a ``moveit_msgs/MotionPlanRequest``), e.g. in VAMP's ``resources/<robot>/problems.tar.bz2``.
:func:`convert_mbm` turns every scene family into one ``<scene>.json`` file in the
``problem-set/1`` format (see the benchmark FORMAT notes).

Conventions of the conversion:

* a ``box`` primitive's ``dimensions`` are full side lengths and become ``half_extents``;
  a ``cylinder``'s ``dimensions`` are ``[height, radius]`` (shape_msgs/SolidPrimitive) and become
  ``length`` (the full height, centred) and ``radius``; a ``sphere``'s are ``[radius]``;
* MoveIt orientations are ``[x, y, z, w]`` lists (or ``{x, y, z, w}`` mappings); they are written
  as ``quaternion_xyzw`` (spheres get none) after normalising, ``q / sqrt(x*x + y*y + z*z + w*w)``
  applied twice: the 16-digit quaternions of MotionBenchMaker are up to 4e-16 off unit length
  and one pass leaves some of them one ulp off, so that re-normalising would change them again;
* the optional object ``pose`` of newer ``moveit_msgs/CollisionObject`` messages is composed with
  each primitive pose;
* an object with one primitive keeps its ``id`` as the obstacle name; an object with several
  primitives gives ``<id>_0``, ``<id>_1``, ...; obstacles keep the order of the scene file;
* ``start`` comes from the request's ``start_state`` and ``goal`` from its single goal
  constraint's ``joint_constraints``, both ordered by the robot's planned joints;
* the locked joints (the Panda fingers, opened to 0.065 m by MotionBenchMaker) take their value
  from the start states when present, else the default of the robot;
* the scene family is the directory name without its ``_<robot>`` suffix (``cage_panda`` ->
  ``cage``), and problem ``N`` (``sceneNNNN.yaml`` + ``requestNNNN.yaml``) is named ``cage_NNNN``
  (four digits); problems are sorted by number;
* the output is compact JSON (``separators=(",", ":")``, no trailing newline) with the keys in
  the order of the format description; files are parsed with PyYAML's safe loader (its C
  version when available: about 7 times faster than ``yaml.safe_load``, same result).

PyYAML is an optional dependency: ``pip install apf3d[mbm]`` (or ``pip install pyyaml``).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import re
import tarfile
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

from apf3d.exceptions import RobotNotFound, SceneError
from apf3d.problems.checks import quaternion_problem
from apf3d.result import write_text_atomic

__all__ = ["FORMAT", "ROBOTS", "SOURCE", "RobotSpec", "convert_mbm"]

FORMAT = "problem-set/1"
SOURCE = "MotionBenchMaker via VAMP resources"


@dataclass(frozen=True)
class RobotSpec:
    """The joints of one robot in a problem set.

    Attributes:
        joint_names: The planned joints, in the order of every start and goal vector.
        locked_joints: Joints held fixed, with their default value (metres or radians).
    """

    joint_names: tuple[str, ...]
    locked_joints: Mapping[str, float] = field(default_factory=dict)


ROBOTS: dict[str, RobotSpec] = {
    "panda": RobotSpec(
        joint_names=tuple(f"panda_joint{i}" for i in range(1, 8)),
        locked_joints={"panda_finger_joint1": 0.065, "panda_finger_joint2": 0.065},
    ),
}

_FILE_RE = re.compile(r"(?:^|/)(?P<dir>[^/]+)/(?P<kind>scene|request)(?P<num>\d+)\.yaml$")
_PRIMITIVE_CODES = {1: "box", 2: "sphere", 3: "cylinder", 4: "cone"}
_DIMENSIONS = {"box": 3, "sphere": 1, "cylinder": 2}
_IDENTITY = ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])


@dataclass
class _Problem:
    """One scene/request pair of files: their labels and contents."""

    scene: tuple[str, bytes] | None = None
    request: tuple[str, bytes] | None = None


def convert_mbm(
    source: str | os.PathLike[str], out_dir: str | os.PathLike[str], robot: str = "panda"
) -> list[pathlib.Path]:
    """Convert MotionBenchMaker MoveIt YAML problems into ``problem-set/1`` JSON files.

    This is what ``apf3d import-mbm ARCHIVE_OR_DIR OUT_DIR`` runs. Every input file is read and
    checked before anything is written, so malformed input leaves ``out_dir`` unchanged.

    Args:
        source: A ``.tar.bz2``, ``.tar.gz`` or ``.tar`` archive, or a directory, holding
            ``<scene>_<robot>/sceneNNNN.yaml`` and ``requestNNNN.yaml`` files at any depth
            (VAMP's archives use ``problems/<scene>_<robot>/``). The archive is read in memory,
            never extracted.
        out_dir: Directory to write ``<scene>.json`` into, one file per scene family; it is
            created if needed and existing files are replaced atomically.
        robot: Robot name, a key of :data:`ROBOTS`.

    Returns:
        The written file paths, sorted.

    Raises:
        RobotNotFound: ``robot`` is not a key of :data:`ROBOTS`.
        SceneError: The source is missing or not an archive or directory, holds no problems or
            an unsafe archive member, or a file is malformed (the error names the file or
            archive member and the key).
        ImportError: PyYAML is not installed.
    """
    spec = _robot_spec(robot)
    yaml = _import_yaml()
    families = _group(_read_source(pathlib.Path(source)), robot, str(source))
    documents = {
        family: _problem_set(family, problems, robot, spec, yaml)
        for family, problems in families.items()
    }
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for family, document in documents.items():
        path = out / f"{family}.json"
        _write_atomic(path, json.dumps(document, separators=(",", ":"), allow_nan=False))
        written.append(path)
    return sorted(written)


def _robot_spec(robot: str) -> RobotSpec:
    """Return the :class:`RobotSpec` of ``robot`` or raise :class:`RobotNotFound`."""
    try:
        return ROBOTS[robot]
    except KeyError:
        raise RobotNotFound(
            f"unknown robot {robot!r} for MotionBenchMaker import; valid names: "
            + ", ".join(sorted(ROBOTS))
        ) from None


def _import_yaml() -> ModuleType:
    """Import PyYAML lazily, with an installation hint if it is missing."""
    try:
        import yaml
    except ImportError as exc:
        raise ImportError(
            "importing MotionBenchMaker problems needs PyYAML: "
            "pip install pyyaml (or pip install apf3d[mbm])"
        ) from exc
    return yaml


# --------------------------------------------------------------------------- reading the source


def _read_source(source: pathlib.Path) -> list[tuple[str, str, bytes]]:
    """Read the problem files of an archive or directory.

    Returns:
        ``(match_name, label, data)`` per scene/request file: the posix path matched against
        the layout, the name for error messages and the file's bytes.
    """
    if source.is_dir():
        return _read_directory(source)
    if not source.exists():
        raise SceneError(str(source), None, "no such file or directory")
    if not source.is_file() or not tarfile.is_tarfile(source):
        raise SceneError(
            str(source), None, "not a directory or a .tar, .tar.gz or .tar.bz2 archive"
        )
    try:
        return _read_archive(source)
    except (tarfile.TarError, EOFError, zlib.error, OSError) as exc:
        raise SceneError(str(source), None, f"cannot read the archive: {exc}") from exc


def _read_directory(root: pathlib.Path) -> list[tuple[str, str, bytes]]:
    """Read every scene/request file under ``root`` (names relative to its parent)."""
    files = []
    for path in sorted(root.rglob("*.yaml")):
        name = path.relative_to(root.parent).as_posix()
        if _FILE_RE.search(name) and path.is_file():
            files.append((name, str(path), path.read_bytes()))
    return files


def _read_archive(archive: pathlib.Path) -> list[tuple[str, str, bytes]]:
    """Read every scene/request member of a tar archive in one sequential pass."""
    files = []
    with tarfile.open(archive, "r:*") as tar:
        for member in tar:
            name = member.name
            parts = pathlib.PurePosixPath(name).parts
            if name.startswith(("/", "\\")) or ".." in parts or re.match(r"^[A-Za-z]:", name):
                raise SceneError(name, None, "unsafe archive member path (absolute or '..')")
            if not _FILE_RE.search(name):
                continue
            if not member.isfile():
                raise SceneError(name, None, "archive member is not a regular file")
            handle = tar.extractfile(member)
            if handle is None:  # pragma: no cover - isfile() members always have data
                raise SceneError(name, None, "cannot read archive member")
            files.append((name, name, handle.read()))
    return files


def _group(
    files: list[tuple[str, str, bytes]], robot: str, source: str
) -> dict[str, dict[int, _Problem]]:
    """Group files into scene families (sorted) and problems by number."""
    families: dict[str, dict[int, _Problem]] = {}
    directories: dict[str, str] = {}
    for name, label, data in files:
        match = _FILE_RE.search(name)
        if match is None:  # pragma: no cover - the readers only return matching names
            continue
        directory = name[: match.start("kind")]
        family = match["dir"].removesuffix(f"_{robot}") or match["dir"]
        if family.startswith("."):
            raise SceneError(label, None, "not in a <scene>_<robot> directory")
        if directories.setdefault(family, directory) != directory:
            raise SceneError(label, None, f"scene family {family!r} also in {directories[family]}")
        problem = families.setdefault(family, {}).setdefault(int(match["num"]), _Problem())
        if getattr(problem, match["kind"]) is not None:
            raise SceneError(label, None, f"duplicate {match['kind']} number {match['num']}")
        setattr(problem, match["kind"], (label, data))
    if not families:
        raise SceneError(source, None, "no <scene>_<robot>/sceneNNNN.yaml files found")
    return dict(sorted(families.items()))


# ------------------------------------------------------------------------ building the documents


def _problem_set(
    family: str, problems: dict[int, _Problem], robot: str, spec: RobotSpec, yaml: ModuleType
) -> dict[str, Any]:
    """Build the ``problem-set/1`` document of one scene family."""
    entries = []
    locked: dict[str, tuple[float, str]] = {}
    for number, files in sorted(problems.items()):
        entry, fingers, request_file = _problem(family, number, files, spec, yaml)
        for joint, value in fingers.items():
            first = locked.setdefault(joint, (value, request_file))
            if first[0] != value:
                raise SceneError(
                    request_file,
                    "start_state.joint_state.position",
                    f"{joint} = {value} but {first[0]} in {first[1]}",
                )
        entries.append(entry)
    return {
        "format": FORMAT,
        "robot": robot,
        "source": SOURCE,
        "scene": family,
        "joint_names": list(spec.joint_names),
        "locked_joints": {
            joint: locked[joint][0] if joint in locked else float(default)
            for joint, default in spec.locked_joints.items()
        },
        "problems": entries,
    }


def _problem(
    family: str, number: int, files: _Problem, spec: RobotSpec, yaml: ModuleType
) -> tuple[dict[str, Any], dict[str, float], str]:
    """Convert one scene/request pair.

    Returns:
        The problem entry, the locked-joint values of its start state and the request's label.
    """
    if files.scene is None:
        label = files.request[0] if files.request else family
        raise SceneError(label, None, f"no matching scene{number:04d}.yaml")
    if files.request is None:
        raise SceneError(files.scene[0], None, f"no matching request{number:04d}.yaml")
    scene_file, request_file = files.scene[0], files.request[0]
    scene, request = _load(yaml, *files.scene), _load(yaml, *files.request)
    start, fingers = _start(request, spec, request_file)
    entry = {
        "name": f"{family}_{number:04d}",
        "start": start,
        "goal": _goal(request, spec, request_file),
        "obstacles": _obstacles(scene, scene_file),
    }
    return entry, fingers, request_file


def _load(yaml: ModuleType, label: str, data: bytes) -> Mapping[str, Any]:
    """Parse one YAML file safely (the C loader when PyYAML has it) into a mapping."""
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        document = yaml.load(data, Loader=loader)  # noqa: S506 - a safe loader
    except yaml.YAMLError as exc:
        raise SceneError(label, None, f"invalid YAML: {exc}") from exc
    if not isinstance(document, Mapping):
        raise SceneError(label, None, "the file is not a YAML mapping")
    return document


def _get(node: Any, key: str, file: str, path: str, kind: type | tuple[type, ...]) -> Any:
    """Return ``node[key]`` checked to be a ``kind``; ``path`` is the key path of ``node``."""
    where = f"{path}.{key}" if path else key
    if not isinstance(node, Mapping) or key not in node:
        raise SceneError(file, where, "missing key")
    value = node[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(value, kinds) or isinstance(value, str) and str not in kinds:
        raise SceneError(file, where, f"expected a {_kind_name(kind)}, got {value!r}")
    return value


def _kind_name(kind: type | tuple[type, ...]) -> str:
    """Name a type (or tuple of types) for error messages."""
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names: dict[Any, str] = {list: "list", Mapping: "mapping", str: "string"}
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def _number(value: Any, file: str, key: str) -> float:
    """Return ``value`` as a finite float or raise :class:`SceneError`."""
    if isinstance(value, str):  # PyYAML reads YAML 1.1 floats such as 1e-05 as strings
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SceneError(file, key, f"expected a finite number, got {value!r}")
    return float(value)


def _vector(value: Any, names: str, file: str, key: str) -> list[float]:
    """Read a list of ``len(names)`` numbers or a mapping with the keys of ``names``."""
    if isinstance(value, Mapping):
        missing = [n for n in names if n not in value]
        if missing:
            raise SceneError(file, f"{key}.{missing[0]}", "missing key")
        value = [value[n] for n in names]
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != len(names):
        raise SceneError(file, key, f"expected {len(names)} numbers ({', '.join(names)})")
    return [_number(v, file, f"{key}[{i}]") for i, v in enumerate(value)]


def _joint_values(
    names: Sequence[str], values: Sequence[Any], wanted: Sequence[str], file: str, key: str
) -> dict[str, float]:
    """Map joint names to values, checking that every ``wanted`` joint is there."""
    if len(names) != len(values):
        raise SceneError(file, key, f"{len(names)} joint names but {len(values)} values")
    table = {
        str(n): _number(v, file, f"{key}[{i}]")
        for i, (n, v) in enumerate(zip(names, values, strict=True))
    }
    missing = [j for j in wanted if j not in table]
    if missing:
        raise SceneError(file, key, f"no value for joint(s) {', '.join(missing)}")
    return table


def _start(
    request: Mapping[str, Any], spec: RobotSpec, file: str
) -> tuple[list[float], dict[str, float]]:
    """Read the start vector and any locked-joint values from a request's ``start_state``."""
    state = _get(request, "start_state", file, "", Mapping)
    joints = _get(state, "joint_state", file, "start_state", Mapping)
    names = _get(joints, "name", file, "start_state.joint_state", list)
    values = _get(joints, "position", file, "start_state.joint_state", list)
    table = _joint_values(names, values, spec.joint_names, file, "start_state.joint_state.position")
    fingers = {j: table[j] for j in spec.locked_joints if j in table}
    return [table[j] for j in spec.joint_names], fingers


def _goal(request: Mapping[str, Any], spec: RobotSpec, file: str) -> list[float]:
    """Read the goal vector from a request's single goal constraint."""
    constraints = _get(request, "goal_constraints", file, "", list)
    if len(constraints) != 1:
        raise SceneError(
            file,
            "goal_constraints",
            f"expected exactly one goal constraint, got {len(constraints)}",
        )
    joints = _get(constraints[0], "joint_constraints", file, "goal_constraints[0]", list)
    names, values = [], []
    for i, joint in enumerate(joints):
        path = f"goal_constraints[0].joint_constraints[{i}]"
        names.append(_get(joint, "joint_name", file, path, str))
        values.append(_get(joint, "position", file, path, (int, float, str)))
    key = "goal_constraints[0].joint_constraints"
    table = _joint_values(names, values, spec.joint_names, file, key)
    return [table[j] for j in spec.joint_names]


def _obstacles(scene: Mapping[str, Any], file: str) -> list[dict[str, Any]]:
    """Convert the collision objects of a planning scene, in file order."""
    world = _get(scene, "world", file, "", Mapping)
    objects = _get(world, "collision_objects", file, "world", list)
    obstacles = []
    for i, obj in enumerate(objects):
        obstacles.extend(_object(obj, file, f"world.collision_objects[{i}]"))
    return obstacles


def _object(obj: Any, file: str, path: str) -> list[dict[str, Any]]:
    """Convert one ``moveit_msgs/CollisionObject`` into one obstacle per primitive."""
    name = str(_get(obj, "id", file, path, (str, int)))
    for unsupported in ("meshes", "planes"):
        if obj.get(unsupported):
            raise SceneError(file, f"{path}.{unsupported}", "only primitives are supported")
    primitives = _get(obj, "primitives", file, path, list)
    poses = _get(obj, "primitive_poses", file, path, list)
    if len(poses) != len(primitives):
        raise SceneError(
            file, f"{path}.primitive_poses", f"{len(poses)} poses for {len(primitives)} primitives"
        )
    frame = _pose(obj["pose"], file, f"{path}.pose") if "pose" in obj else None
    obstacles = []
    for k, (primitive, pose) in enumerate(zip(primitives, poses, strict=True)):
        position, quaternion = _pose(pose, file, f"{path}.primitive_poses[{k}]")
        if frame is not None and frame != _IDENTITY:
            position, quaternion = _compose(frame, (position, quaternion))
            quaternion = _unit(quaternion, file, f"{path}.pose.orientation")
        label = name if len(primitives) == 1 else f"{name}_{k}"
        obstacles.append(
            _shape(label, primitive, position, quaternion, file, f"{path}.primitives[{k}]")
        )
    return obstacles


def _pose(pose: Any, file: str, path: str) -> tuple[list[float], list[float]]:
    """Read a ``geometry_msgs/Pose``: position ``[x, y, z]`` and orientation ``[x, y, z, w]``."""
    position = _vector(
        _get(pose, "position", file, path, (list, Mapping)), "xyz", file, f"{path}.position"
    )
    orientation = _get(pose, "orientation", file, path, (list, Mapping))
    quaternion = _vector(orientation, "xyzw", file, f"{path}.orientation")
    return position, _unit(quaternion, file, f"{path}.orientation")


def _unit(quaternion: list[float], file: str, key: str) -> list[float]:
    """Normalise a quaternion, twice (see the module notes), or raise if it is zero (the test of
    the scene loader, :func:`~apf3d.problems.checks.quaternion_problem`)."""
    for _ in range(2):
        bad = quaternion_problem(quaternion, key)
        if bad is not None:
            raise SceneError(file, *bad)
        norm = math.sqrt(sum(c * c for c in quaternion))
        quaternion = [c / norm for c in quaternion]
    return quaternion


def _shape(
    name: str, primitive: Any, position: list[float], quaternion: list[float], file: str, path: str
) -> dict[str, Any]:
    """Convert one ``shape_msgs/SolidPrimitive`` at a pose into an obstacle entry."""
    raw = _get(primitive, "type", file, path, (str, int))
    kind = _PRIMITIVE_CODES.get(raw, "") if isinstance(raw, int) else raw.lower()
    if kind not in _DIMENSIONS:
        raise SceneError(
            file,
            f"{path}.type",
            f"unknown or unsupported primitive type {raw!r} "
            f"(supported: {', '.join(sorted(_DIMENSIONS))})",
        )
    raw_dims = _get(primitive, "dimensions", file, path, list)
    if len(raw_dims) != _DIMENSIONS[kind]:
        raise SceneError(
            file,
            f"{path}.dimensions",
            f"a {kind} needs {_DIMENSIONS[kind]} dimensions, got {len(raw_dims)}",
        )
    dims = [_number(d, file, f"{path}.dimensions[{i}]") for i, d in enumerate(raw_dims)]
    if min(dims) <= 0.0:
        raise SceneError(file, f"{path}.dimensions", f"dimensions must be positive, got {dims}")
    entry: dict[str, Any] = {"name": name, "type": kind, "position": position}
    if kind == "sphere":
        entry["radius"] = dims[0]
    elif kind == "box":
        entry.update(quaternion_xyzw=quaternion, half_extents=[d / 2.0 for d in dims])
    else:  # cylinder: [height, radius]
        entry.update(quaternion_xyzw=quaternion, radius=dims[1], length=dims[0])
    return entry


def _compose(
    frame: tuple[list[float], list[float]], local: tuple[list[float], list[float]]
) -> tuple[list[float], list[float]]:
    """Return the pose ``frame * local`` (quaternions ``[x, y, z, w]``)."""
    (p, q), (lp, lq) = frame, local
    x, y, z, w = q
    # rotate lp by q: v + 2 w (u x v) + 2 u x (u x v), with u = (x, y, z)
    cx, cy, cz = y * lp[2] - z * lp[1], z * lp[0] - x * lp[2], x * lp[1] - y * lp[0]
    dx, dy, dz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    position = [
        p[0] + lp[0] + 2 * (w * cx + dx),
        p[1] + lp[1] + 2 * (w * cy + dy),
        p[2] + lp[2] + 2 * (w * cz + dz),
    ]
    a, b, c, d = lq
    quaternion = [
        w * a + x * d + y * c - z * b,
        w * b - x * c + y * d + z * a,
        w * c + x * b - y * a + z * d,
        w * d - x * a - y * b - z * c,
    ]
    return position, quaternion


def _write_atomic(path: pathlib.Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`apf3d.result.write_text_atomic`)."""
    write_text_atomic(path, text)
