"""Tessellation of the primitives: counts, outward normals, areas, cache, batched transform."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.render.geometry import MIN_SIDES, cull_back_faces, mesh, to_camera

from .conftest import Part

AREA_TOLERANCE = 1e-9  # exact for boxes and planes (m^2, relative)
POLYGON_AREA_TOLERANCE = 0.03  # a 16-gon's area and perimeter are within 3 % of a circle's
GEOMETRY_TOLERANCE = 1e-12


def polygon_area(vertices: np.ndarray) -> float:
    """Area of a planar polygon (n, 3) (the shoelace formula in 3-D), m^2."""
    cross = np.cross(vertices, np.roll(vertices, -1, axis=0)).sum(axis=0)
    return 0.5 * float(np.linalg.norm(cross))


def polygons_of(m):
    return [m.vertices[m.offsets[i] : m.offsets[i + 1]] for i in range(m.count)]


@pytest.mark.parametrize(
    ("shape", "size"),
    [
        ("box", (0.1, 0.2, 0.3)),
        ("box", (1.0, 0.6, 0.3)),
        ("cylinder", (0.05, 0.8)),
        ("cylinder", (0.5, 0.1)),
        ("plane", (2.0, 1.1)),
    ],
)
def test_polygons_are_planar_with_unit_normals_and_short_edges(shape, size):
    m = mesh(shape, size, 0.25)
    for polygon, normal in zip(polygons_of(m), m.normals, strict=True):
        assert np.linalg.norm(normal) == pytest.approx(1.0)
        assert np.abs((polygon - polygon[0]) @ normal).max() < GEOMETRY_TOLERANCE
        if len(polygon) == 4:  # caps are n-gons; every other polygon is a cell <= max edge
            edges = np.linalg.norm(np.roll(polygon, -1, axis=0) - polygon, axis=1)
            assert edges.max() <= 0.25 + 1e-9


def test_box_faces_point_outward_and_cover_the_surface():
    size = (0.7, 0.3, 0.2)
    m = mesh("box", size, 0.25)
    points = np.array([p.mean(axis=0) for p in polygons_of(m)])
    assert (np.einsum("ij,ij->i", points, m.normals) > 0).all()  # centred box: outward
    area = sum(polygon_area(p) for p in polygons_of(m))
    x, y, z = size
    assert area == pytest.approx(2 * (x * y + y * z + z * x), rel=AREA_TOLERANCE)
    assert m.count == 2 * (3 * 2 + 3 * 1 + 2 * 1)  # 0.7 m -> 3 cells, 0.3 m -> 2, 0.2 m -> 1
    assert m.closed


def test_cylinder_has_sides_and_two_caps():
    radius, length = 0.05, 0.6
    m = mesh("cylinder", (radius, length), 0.25)
    sizes = np.diff(m.offsets)
    caps = np.flatnonzero(sizes != 4)
    assert len(caps) == 2 and (sizes[caps] >= MIN_SIDES).all()
    assert sorted(m.normals[caps, 2].tolist()) == [-1.0, 1.0]
    sides = np.flatnonzero(sizes == 4)
    assert len(sides) == MIN_SIDES * 3  # 0.6 m in 0.25 m cells: 3 rings
    side_area = sum(polygon_area(p) for i, p in enumerate(polygons_of(m)) if i in set(sides))
    assert side_area == pytest.approx(2 * math.pi * radius * length, rel=POLYGON_AREA_TOLERANCE)
    centres = np.array([p.mean(axis=0) for p in polygons_of(m)])
    assert (np.einsum("ij,ij->i", centres, m.normals) > 0).all()


def test_plane_is_a_grid_of_open_cells():
    m = mesh("plane", (2.0, 1.1), 0.25)
    assert m.count == 8 * 5 and not m.closed
    assert (m.normals == [0.0, 0.0, 1.0]).all()
    assert sum(polygon_area(p) for p in polygons_of(m)) == pytest.approx(2.2, rel=AREA_TOLERANCE)


def test_meshes_are_cached_and_read_only():
    assert mesh("box", (0.1, 0.1, 0.1)) is mesh("box", (0.1, 0.1, 0.1))
    with pytest.raises(ValueError):
        mesh("box", (0.1, 0.1, 0.1)).vertices[0, 0] = 1.0


@pytest.mark.parametrize(
    ("shape", "size", "message"),
    [
        ("sphere", (0.1,), "unknown primitive shape 'sphere'"),
        ("box", (0.1, 0.2), "3 positive"),
        ("cylinder", (0.1, -1.0), "2 positive"),
        ("plane", (1.0, math.nan), "2 positive"),
    ],
)
def test_bad_primitives_are_named(shape, size, message):
    with pytest.raises(ValueError, match=message):
        mesh(shape, size)


def test_to_camera_is_the_rigid_transform_of_each_primitive():
    rng = np.random.default_rng(5)
    parts = []
    for i, (shape, size) in enumerate(
        [("box", (0.2, 0.3, 0.4)), ("cylinder", (0.1, 0.5)), ("plane", (1.0, 1.0))]
    ):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.random(random_state=i).as_matrix()
        pose[:3, 3] = rng.uniform(-1, 1, 3)
        parts.append(Part(shape, size, pose, (0.1 * i, 0.5, 1.0)))
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=9).as_matrix()
    T[:3, 3] = (0.3, -0.2, 1.0)
    polygons = to_camera(parts, T)
    start = 0
    for i, part in enumerate(parts):
        local = mesh(part.shape, part.size)
        M = T @ part.pose
        n = len(local.vertices)
        expected = local.vertices @ M[:3, :3].T + M[:3, 3]
        np.testing.assert_allclose(polygons.vertices[start : start + n], expected, atol=1e-12)
        mine = polygons.owner == i
        np.testing.assert_allclose(polygons.normals[mine], local.normals @ M[:3, :3].T, atol=1e-12)
        assert (polygons.rgb[mine] == part.rgb).all()
        start += n
    assert to_camera([], T).count == 0


def test_back_faces_of_solids_are_culled_but_planes_are_two_sided():
    ahead = np.eye(4)
    ahead[2, 3] = 2.0  # 2 m along the optical axis (camera frame = base here)
    box = Part("box", (0.1, 0.1, 0.1), ahead, (1, 1, 1))
    plane = Part("plane", (0.1, 0.1), ahead, (1, 1, 1))
    assert cull_back_faces(to_camera([box], np.eye(4))).count == 1  # only the face toward us
    assert cull_back_faces(to_camera([plane], np.eye(4))).count == 1  # its back is seen too


def test_a_pose_that_is_not_4x4_is_named():
    good = Part("box", (0.1, 0.1, 0.1), np.eye(4), (1, 1, 1))
    bad = Part("box", (0.1, 0.1, 0.1), np.eye(3), (1, 1, 1))
    with pytest.raises(ValueError, match=r"4x4 transform, got shapes \[\(3, 3\), \(4, 4\)\]"):
        to_camera([good, bad], np.eye(4))
