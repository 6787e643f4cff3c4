"""Tests of apf3d.problems.sensors: point-cloud files, depth PNGs, projection, self-filter."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from apf3d.exceptions import InvalidParameter, SceneError
from apf3d.problems import sensors
from apf3d.problems.sensors import (
    decode_png16,
    depth_to_points,
    encode_png16,
    read_depth,
    read_points,
    remove_points_near,
    transform_points,
    write_depth_png,
    write_points,
)

RNG = np.random.default_rng(0)
PTS = RNG.uniform(-2, 2, size=(500, 3))


# ------------------------------------------------------------------------------ writers
def text(p):
    """x y z with every digit (repr of Python floats round-trips)."""
    return " ".join(repr(float(v)) for v in p)


def ply_bytes(points, fmt="binary_little_endian", xyz_type="float", extra=True, tail=b"",
              n=None, more_elements=""):
    """A PLY with x y z (and, with ``extra``, an intensity before and a uchar after)."""
    n = len(points) if n is None else n
    props = (["property float intensity"] if extra else []) + [
        f"property {xyz_type} {a}" for a in "xyz"] + (["property uchar red"] if extra else [])
    header = (f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {n}\n" + "\n".join(props)
              + f"\n{more_elements}end_header\n").encode()
    if fmt == "ascii":
        rows = [(f"7 {text(p)} 3" if extra else text(p)) for p in points]
        return header + ("\n".join(rows) + "\n").encode() + tail
    order = "<" if fmt == "binary_little_endian" else ">"
    t = order + {"float": "f4", "double": "f8", "float64": "f8", "float32": "f4"}[xyz_type]
    fields = ([("i", order + "f4")] if extra else []) + [(a, t) for a in "xyz"] + (
        [("r", "u1")] if extra else [])
    arr = np.zeros(len(points), dtype=fields)
    for k, a in enumerate("xyz"):
        arr[a] = points[:, k]
    return header + arr.tobytes() + tail


def pcd_bytes(points, data="binary", n=None, extra=True):
    n = len(points) if n is None else n
    if extra:
        head = ("FIELDS x y z rgb normal\nSIZE 4 4 4 4 8\nTYPE F F F U F\nCOUNT 1 1 1 1 3\n")
    else:
        head = "FIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\n"
    header = (f"# .PCD v0.7\nVERSION 0.7\n{head}WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
              f"POINTS {n}\nDATA {data}\n").encode()
    if data == "ascii":
        if extra:
            rows = [f"{text(p)} 255 0.1 0.2 0.3" for p in points]
        else:
            rows = [text(p) for p in points]
        return header + ("\n".join(rows) + "\n").encode()
    if extra:
        dt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4"), ("n", "<f8", (3,))]
    else:
        dt = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    arr = np.zeros(len(points), dtype=dt)
    for k, a in enumerate("xyz"):
        arr[a] = points[:, k]
    return header + arr.tobytes()


# ------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("xyz_type", ["float", "double"])
@pytest.mark.parametrize("extra", [True, False])
def test_ply_round_trip(tmp_path, fmt, xyz_type, extra):
    f = tmp_path / "c.ply"
    f.write_bytes(ply_bytes(PTS, fmt, xyz_type, extra))
    got = read_points(f)
    assert got.dtype == np.float64 and got.shape == PTS.shape
    want = PTS.astype(np.float32).astype(np.float64) if (
        xyz_type == "float" and fmt != "ascii") else PTS
    np.testing.assert_array_equal(got, want)


def test_ply_with_a_face_element_after_the_vertices(tmp_path):
    faces = "element face 2\nproperty list uchar int vertex_indices\n"
    tail = struct.pack("<B3i", 3, 0, 1, 2) + struct.pack("<B3i", 3, 1, 2, 3)
    f = tmp_path / "m.ply"
    f.write_bytes(ply_bytes(PTS[:4], more_elements=faces, tail=tail))
    np.testing.assert_array_equal(read_points(f), PTS[:4].astype(np.float32))
    f.write_bytes(ply_bytes(PTS[:4], "ascii", more_elements=faces, tail=b"3 0 1 2\n3 1 2 3\n"))
    np.testing.assert_array_equal(read_points(f), PTS[:4])


@pytest.mark.parametrize("data", ["ascii", "binary"])
@pytest.mark.parametrize("extra", [True, False])
def test_pcd_round_trip(tmp_path, data, extra):
    f = tmp_path / "c.pcd"
    f.write_bytes(pcd_bytes(PTS, data, extra=extra))
    want = PTS.astype(np.float32).astype(np.float64) if (extra and data == "binary") else PTS
    np.testing.assert_array_equal(read_points(f), want)


def test_npy_and_writers_round_trip(tmp_path):
    write_points(tmp_path / "a.npy", PTS)
    np.testing.assert_array_equal(read_points(tmp_path / "a.npy"), PTS)
    write_points(tmp_path / "a.ply", PTS)
    np.testing.assert_array_equal(read_points(tmp_path / "a.ply"),
                                  PTS.astype(np.float32).astype(np.float64))
    np.save(tmp_path / "f32.npy", PTS.astype(np.float32))
    assert read_points(tmp_path / "f32.npy").dtype == np.float64
    with pytest.raises(InvalidParameter, match="cannot write"):
        write_points(tmp_path / "a.xyz", PTS)
    with pytest.raises(InvalidParameter, match=r"\(N, 3\)"):
        write_points(tmp_path / "a.npy", PTS[:, :2])


def test_nonfinite_points(tmp_path):
    bad = PTS.copy()
    bad[3, 1] = np.nan
    bad[7, 0] = np.inf
    np.save(tmp_path / "n.npy", bad)
    with pytest.raises(SceneError, match=r"2 of 500 points are NaN or infinite \(first: point 3"):
        read_points(tmp_path / "n.npy")
    assert len(read_points(tmp_path / "n.npy", drop_nonfinite=True)) == 498


# ------------------------------------------------------------------------------ bad files
@pytest.mark.parametrize(("name", "content", "match"), [
    ("a.xyz", b"1 2 3", "unknown point-cloud format '.xyz'"),
    ("a.ply", b"plx\n", "not a PLY file"),
    ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "end_header"),
    ("a.ply", b"ply\nformat binary_middle_endian 1.0\nelement vertex 0\nend_header\n",
     "unsupported PLY format"),
    ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     b"end_header\n1 2\n", "exactly one property 'z'"),
    ("a.ply", b"ply\nformat ascii 1.0\nelement face 0\nend_header\n", "exactly one vertex"),
    ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n",
     "unknown type 'float128'"),
    ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n", "empty"),
    ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n1 2 3\n4 5\n", "expected 3 numbers per row"),
    ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n1 2 a\n", "not a number"),
    ("a.ply", b"ply\nformat ascii 1.0\nelement vertex 60000000\nproperty float x\nproperty "
     b"float y\nproperty float z\nend_header\n", "60000000 points declared .* the limit is "
     "50000000"),
    ("a.pcd", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\n"
     b"DATA binary_compressed\n", "binary_compressed PCD is not supported"),
    ("a.pcd", b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nPOINTS 1\nDATA ascii\n"
     b"1 2\n", "exactly one field 'z'"),
    ("a.pcd", b"FIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n",
     "3 fields but 2 SIZE"),
    ("a.pcd", b"FIELDS x y z\nSIZE 2 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n",
     "unsupported TYPE F SIZE 2"),
    ("a.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA zip\n", "unknown DATA"),
    ("a.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n4 5 6\n",
     "declares 1 rows but the file has 2"),
    ("a.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS x\nDATA ascii\n", "POINTS"),
    ("a.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nBOGUS 1\nDATA ascii\n",
     "unknown PCD header line"),
    ("a.npy", b"not numpy", "not a readable NPY"),
])
def test_bad_point_files(tmp_path, name, content, match):
    f = tmp_path / name
    f.write_bytes(content)
    with pytest.raises(SceneError, match=match) as info:
        read_points(f)
    assert info.value.file == str(f)


def test_headers_that_lie_about_the_size(tmp_path):
    f = tmp_path / "a.ply"
    f.write_bytes(ply_bytes(PTS, n=len(PTS) + 1))
    with pytest.raises(SceneError, match="declares 501 vertices .* only"):
        read_points(f)
    f.write_bytes(ply_bytes(PTS, n=len(PTS) - 1))
    with pytest.raises(SceneError, match="bytes more than the header declares"):
        read_points(f)
    f.write_bytes(ply_bytes(PTS, "ascii", n=len(PTS) + 1))
    with pytest.raises(SceneError, match="declares 501 rows but the file has 500"):
        read_points(f)
    f.write_bytes(ply_bytes(PTS, "ascii", n=len(PTS) - 1))
    with pytest.raises(SceneError, match="declares 499 rows but the file has 500"):
        read_points(f)
    g = tmp_path / "a.pcd"
    g.write_bytes(pcd_bytes(PTS, n=len(PTS) + 1))
    with pytest.raises(SceneError, match="declares 501 points .* only"):
        read_points(g)
    g.write_bytes(pcd_bytes(PTS, n=len(PTS) - 1))
    with pytest.raises(SceneError, match="declares 499 points .* more"):
        read_points(g)
    g.write_bytes(pcd_bytes(PTS, "ascii", n=len(PTS) + 3))
    with pytest.raises(SceneError, match="declares 503 rows but the file has 500"):
        read_points(g)


def test_bad_npy_arrays(tmp_path):
    np.save(tmp_path / "s.npy", np.zeros((4, 2)))
    with pytest.raises(SceneError, match=r"expected an \(N, 3\) array, got shape \(4, 2\)"):
        read_points(tmp_path / "s.npy")
    np.save(tmp_path / "e.npy", np.zeros((0, 3)))
    with pytest.raises(SceneError, match="the cloud is empty"):
        read_points(tmp_path / "e.npy")
    np.save(tmp_path / "c.npy", np.zeros((2, 3), complex))
    with pytest.raises(SceneError, match="numeric"):
        read_points(tmp_path / "c.npy")
    with pytest.raises(SceneError, match="no such file"):
        read_points(tmp_path / "missing.ply")


def test_point_limit_is_checked_before_reading(tmp_path, monkeypatch):
    monkeypatch.setattr(sensors, "MAX_POINTS", 100)
    f = tmp_path / "a.ply"
    f.write_bytes(ply_bytes(PTS))
    with pytest.raises(SceneError, match="500 points declared"):
        read_points(f)


# ------------------------------------------------------------------------------ PNG
@pytest.mark.parametrize("filters", [0, 1, 2, 3, 4, "mixed"])
def test_png_round_trip_every_filter(tmp_path, filters):
    rng = np.random.default_rng(1)
    px = rng.integers(0, 65536, size=(23, 17), dtype=np.uint16)
    px[5:9] = 40000  # smooth rows too
    ft = [0, 1, 2, 3, 4] * 4 + [4, 3, 1] if filters == "mixed" else filters
    data = encode_png16(px, ft)
    raw = zlib.decompress(data[8 + 25 + 8:-12 - 4])
    assert raw[0] == (ft[0] if isinstance(ft, list) else ft)  # the filter really is used
    np.testing.assert_array_equal(decode_png16(data), px)
    depth = px.astype(float) / 1000.0
    write_depth_png(tmp_path / "d.png", depth, ft)
    np.testing.assert_array_equal(read_depth(tmp_path / "d.png"), depth)


def test_depth_png_units_and_missing(tmp_path):
    d = np.array([[0.0, np.nan, 1.2345], [-1.0, 65.535, 0.0004]])
    write_depth_png(tmp_path / "d.png", d)
    np.testing.assert_allclose(read_depth(tmp_path / "d.png"),
                               [[0, 0, 1.234], [0, 65.535, 0]])  # 1234.5 mm rounds to even
    with pytest.raises(InvalidParameter, match="65.535"):
        write_depth_png(tmp_path / "d.png", np.array([[70.0]]))
    np.save(tmp_path / "d.npy", d)
    np.testing.assert_array_equal(read_depth(tmp_path / "d.npy"), d)
    np.save(tmp_path / "u.npy", np.array([[1500]], np.uint16))
    assert read_depth(tmp_path / "u.npy")[0, 0] == 1.5


def _png(ihdr: bytes, idat: bytes) -> bytes:
    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I",
                                                                      zlib.crc32(kind + body))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat)
            + chunk(b"IEND", b""))


@pytest.mark.parametrize(("data", "match"), [
    (b"GIF89a", "not a PNG"),
    (_png(struct.pack(">IIBBBBB", 2, 2, 8, 0, 0, 0, 0), zlib.compress(b"\0" * 6)),
     "bit depth 8, colour type 0"),
    (_png(struct.pack(">IIBBBBB", 2, 2, 16, 2, 0, 0, 0), zlib.compress(b"\0" * 26)),
     "colour type 2"),
    (_png(struct.pack(">IIBBBBB", 2, 2, 16, 0, 0, 0, 1), zlib.compress(b"\0" * 10)),
     "interlaced"),
    (_png(struct.pack(">IIBBBBB", 2, 2, 16, 0, 0, 0, 0), zlib.compress(b"\0" * 9)),
     "9 bytes of image data, expected 10"),
    (_png(struct.pack(">IIBBBBB", 2, 1, 16, 0, 0, 0, 0), zlib.compress(b"\x07" + b"\0" * 4)),
     "unknown filter type 7"),
    (_png(struct.pack(">IIBBBBB", 2, 1, 16, 0, 0, 0, 0), b"garbage"), "bad zlib"),
    (encode_png16(np.ones((2, 2), np.uint16))[:-20], "truncated|ends before"),
    (encode_png16(np.ones((2, 2), np.uint16)).replace(b"IHDR", b"IHDR", 1)[:30] + b"\0\0"
     + encode_png16(np.ones((2, 2), np.uint16))[32:], "CRC mismatch"),
])
def test_bad_pngs(tmp_path, data, match):
    f = tmp_path / "bad.png"
    f.write_bytes(data)
    with pytest.raises(SceneError, match=match):
        read_depth(f)


def test_bad_depth_files(tmp_path):
    with pytest.raises(SceneError, match="unknown depth-image format '.jpg'"):
        read_depth(tmp_path / "d.jpg")
    np.save(tmp_path / "d.npy", np.zeros(3))
    with pytest.raises(SceneError, match="must be 2-D"):
        read_depth(tmp_path / "d.npy")
    np.save(tmp_path / "d.npy", np.zeros((2, 2), np.int32))
    with pytest.raises(SceneError, match="float metres or uint16"):
        read_depth(tmp_path / "d.npy")


# ------------------------------------------------------------------------------ projection
def test_flat_wall_closed_form():
    """A wall at z = 2 m in front of the camera: x = (u - cx) z / fx, y = (v - cy) z / fy."""
    h, w = 48, 64
    fx, fy, cx, cy = 50.0, 60.0, 31.5, 23.5
    depth = np.full((h, w), 2.0)
    depth[0, 0] = 0.0
    depth[1, 1] = np.nan
    depth[2, 2] = 9.0
    pts = depth_to_points(depth, (fx, fy, cx, cy), max_range=5.0)
    assert len(pts) == h * w - 3
    v, u = np.divmod(np.arange(h * w), w)
    keep = np.ones(h * w, bool)
    keep[[0, w + 1, 2 * w + 2]] = False
    np.testing.assert_allclose(pts[:, 0], (u[keep] - cx) * 2.0 / fx)
    np.testing.assert_allclose(pts[:, 1], (v[keep] - cy) * 2.0 / fy)
    assert (pts[:, 2] == 2.0).all()
    # the camera 1 m up, looking along world +x (optical z -> world x, optical x -> world -y,
    # optical y -> world -z): the wall is the plane x = 2 of the world
    q = np.array([-0.5, 0.5, -0.5, 0.5])  # rotation with columns (0,-1,0), (0,0,-1), (1,0,0)
    world = depth_to_points(depth, (fx, fy, cx, cy), (np.array([0.0, 0.0, 1.0]), q), 5.0)
    np.testing.assert_allclose(world[:, 0], 2.0)
    np.testing.assert_allclose(world[:, 1], -pts[:, 0])
    np.testing.assert_allclose(world[:, 2], 1.0 - pts[:, 1])
    # uint16 millimetres and a stride
    mm = depth_to_points(np.full((h, w), 2000, np.uint16), (fx, fy, cx, cy), stride=4)
    assert len(mm) == (h // 4) * (w // 4)
    np.testing.assert_allclose(mm[1], [(4 - cx) * 2 / fx, (0 - cy) * 2 / fy, 2.0])


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"intrinsics": (1.0, 1.0, 0.0)}, "4 finite numbers"),
    ({"intrinsics": (1.0, np.nan, 0.0, 0.0)}, "4 finite numbers"),
    ({"intrinsics": (0.0, 1.0, 0.0, 0.0)}, "fx, fy must be > 0"),
    ({"intrinsics": "abcd"}, "intrinsics"),
    ({"depth": np.zeros(4)}, "2-D"),
    ({"depth": np.zeros((2, 2), np.int32)}, "float metres or uint16"),
    ({"max_range": 0.0}, "max_range"),
    ({"stride": 0}, "stride"),
    ({"camera_pose": (np.zeros(3), np.zeros(4))}, "must not be zero"),
    ({"camera_pose": (np.zeros(2), np.array([0, 0, 0, 1.0]))}, "position"),
    ({"camera_pose": np.zeros(3)}, "camera_pose"),
])
def test_projection_checks(kwargs, match):
    args = {"depth": np.ones((2, 2)), "intrinsics": (1.0, 1.0, 0.5, 0.5)} | kwargs
    with pytest.raises(InvalidParameter, match=match):
        depth_to_points(**args)


def test_transform_points():
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z
    out = transform_points(np.array([[1.0, 0.0, 0.0]]), [1.0, 2.0, 3.0], q)
    np.testing.assert_allclose(out, [[1.0, 3.0, 3.0]], atol=1e-15)


# ------------------------------------------------------------------------------ self-filter
def test_remove_points_near_against_brute_force():
    rng = np.random.default_rng(5)
    pts = rng.uniform(-1, 1, size=(20000, 3))
    c = rng.uniform(-1, 1, size=(8, 3))
    r = rng.uniform(0.02, 0.2, size=8)
    a = rng.uniform(-1, 1, size=(6, 3))
    b = a + rng.normal(0, 0.3, size=(6, 3))
    rc = rng.uniform(0.02, 0.1, size=6)
    margin = 0.01
    kept = remove_points_near(pts, c, r, margin, capsules=(a, b, rc))
    near = (np.linalg.norm(pts[:, None] - c[None], axis=2) <= r + margin).any(axis=1)
    u = b - a
    t = np.clip(((pts[:, None] - a[None]) * u[None]).sum(-1) / (u * u).sum(-1), 0, 1)
    seg = np.linalg.norm(pts[:, None] - a[None] - t[..., None] * u[None], axis=2)
    near |= (seg <= rc + margin).any(axis=1)
    np.testing.assert_array_equal(kept, pts[~near])
    assert 0 < near.sum() < len(pts)
    np.testing.assert_array_equal(remove_points_near(pts), pts)
    with pytest.raises(InvalidParameter, match="margin"):
        remove_points_near(pts, c, r, -1.0)
    with pytest.raises(InvalidParameter, match="8 centres but 7 radii"):
        remove_points_near(pts, c, r[:7])
