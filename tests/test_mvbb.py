"""Quality of the approximate minimum-volume bounding box."""

import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from boxgrasp import MIN_EXTENT, InputError, mvbb, pca_box
from boxgrasp.teacher.clouds import load_mesh, surface_points

import shapes


def assert_encloses(box, points):
    local = np.abs(box.to_local(points))
    assert (local <= box.half_extents * (1 + 1e-9) + 1e-12).all()


def reference_volume(points: np.ndarray, rotations: int = 4000, seed: int = 0) -> float:
    """A slow brute-force MVBB volume: every hull facet as a box face (with the exact 2D
    minimum-area rectangle around it), and a dense set of random orientations."""
    hull = points[ConvexHull(points).vertices]
    best = np.inf
    for normal in ConvexHull(points).equations[:, :3]:
        helper = np.eye(3)[np.argmin(np.abs(normal))]
        e1 = np.cross(normal, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(normal, e1)
        flat = hull @ np.stack([e1, e2], axis=1)
        outline = flat[ConvexHull(flat).vertices]
        sides = np.roll(outline, -1, axis=0) - outline
        u = sides / np.linalg.norm(sides, axis=1, keepdims=True)
        v = np.stack([-u[:, 1], u[:, 0]], axis=1)
        area = np.ptp(outline @ u.T, axis=0) * np.ptp(outline @ v.T, axis=0)
        best = min(best, area.min() * np.ptp(hull @ normal))
    frames = Rotation.random(rotations, random_state=seed).as_matrix()
    local = np.einsum("kij,ni->knj", frames, hull)
    best = min(best, np.prod(np.ptp(local, axis=1), axis=1).min())
    return float(best)


def interior_box(rng, count=4000):
    extents = rng.uniform(0.02, 0.3, 3)
    rotation = Rotation.random(random_state=rng).as_matrix()
    points = rng.uniform(-0.5, 0.5, (count, 3)) * extents
    return points @ rotation.T + rng.normal(size=3), extents


def surface_box(rng, count=4000):
    extents = rng.uniform(0.02, 0.3, 3)
    rotation = Rotation.random(random_state=rng).as_matrix()
    local = rng.uniform(-0.5, 0.5, (count, 3))
    axis = rng.integers(0, 3, count)
    local[np.arange(count), axis] = rng.choice([-0.5, 0.5], count)
    return (local * extents) @ rotation.T + rng.normal(size=3), extents


@pytest.mark.parametrize("kind", [interior_box, surface_box])
def test_random_boxes_within_one_percent(kind):
    rng = np.random.default_rng(7)
    ratios = []
    for _ in range(200):
        points, extents = kind(rng)
        box = mvbb(points)
        assert_encloses(box, points)
        assert box.volume <= pca_box(points).volume * (1 + 1e-12)
        ratios.append(box.volume / np.prod(extents))
    ratios = np.array(ratios)
    # Interior samples may sit slightly inside the true box; never more than 1% off it.
    assert np.abs(ratios - 1).max() <= 0.01, ratios.max()


def ellipsoid(rng, surface):
    u = rng.normal(size=(300, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if not surface:
        u *= rng.random((300, 1)) ** (1 / 3)
    return u * rng.uniform(0.02, 0.1, 3) @ Rotation.random(random_state=rng).as_matrix().T


def composite(name, rng):
    points = shapes.cloud(name, n=400, seed=int(rng.integers(1000)), noise=0.001,
                          rotation=shapes.random_rotation(rng))
    return points[rng.choice(len(points), 300, replace=False)]


def mesh_cloud(name, rng):
    points = surface_points(load_mesh(name), 300, seed=int(rng.integers(1000)))
    points = points + rng.normal(scale=0.002, size=points.shape)
    return points @ Rotation.random(random_state=rng).as_matrix().T


CASES = (
    [("ellipsoid surface", lambda rng: ellipsoid(rng, True))] * 4
    + [("ellipsoid solid", lambda rng: ellipsoid(rng, False))] * 4
    + [(name, lambda rng, n=name: composite(n, rng)) for name in ("L", "T", "table", "mug")]
    + [(name, lambda rng, n=name: mesh_cloud(n, rng)) for name in ("duck", "mug", "teddy",
                                                                    "bunny")]
)


@pytest.mark.parametrize(("name", "make"), CASES, ids=[c[0] for c in CASES])
def test_non_box_shapes_within_three_percent_of_brute_force(name, make):
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    points = make(rng)
    box = mvbb(points)
    assert_encloses(box, points)
    reference = reference_volume(points)
    assert box.volume <= 1.03 * reference, (box.volume / reference)


def test_degenerate_inputs_get_minimum_thickness():
    rng = np.random.default_rng(0)
    planar = np.c_[rng.uniform(-0.1, 0.1, (500, 2)), np.zeros(500)]
    planar = planar @ Rotation.random(random_state=1).as_matrix().T
    box = mvbb(planar)
    assert np.isclose(box.extents.min(), MIN_EXTENT)
    assert_encloses(box, planar)
    line = np.outer(rng.uniform(-0.2, 0.2, 100), [1.0, 2.0, 3.0])
    box = mvbb(line)
    assert np.isclose(np.sort(box.extents)[:2], MIN_EXTENT).all()
    assert box.extents.max() == pytest.approx(np.ptp(line @ [1, 2, 3] / np.sqrt(14)), rel=1e-6)
    single = mvbb([[0.1, 0.2, 0.3]])
    assert np.allclose(single.extents, MIN_EXTENT)
    assert np.allclose(single.center, [0.1, 0.2, 0.3])
    repeated = mvbb(np.tile([[1.0, 2.0, 3.0]], (50, 1)))
    assert np.allclose(repeated.extents, MIN_EXTENT)


@pytest.mark.parametrize("bad", [np.zeros((0, 3)), np.zeros((5, 2)), [[0, 0, np.nan]], "x"])
def test_bad_input(bad):
    with pytest.raises(InputError):
        mvbb(bad)


coordinates = st.floats(-1.0, 1.0, allow_nan=False, width=64)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 400), st.just(3)), elements=coordinates))
def test_property_encloses_every_point(points):
    box = mvbb(points)
    assert np.isfinite(box.extents).all() and (box.extents >= MIN_EXTENT).all()
    assert_encloses(box, points)
    assert box.volume <= pca_box(points).volume * (1 + 1e-9)


@settings(max_examples=40, deadline=None)
@given(
    arrays(np.float64, (200, 3), elements=coordinates),
    st.integers(0, 2**32 - 1),
)
def test_property_rotation_invariance(points, seed):
    rotation = Rotation.random(random_state=seed).as_matrix()
    turned = points @ rotation.T + [0.3, -0.2, 0.1]
    a, b = mvbb(points), mvbb(turned)
    assert_encloses(b, turned)
    assert b.volume == pytest.approx(a.volume, rel=0.03, abs=1e-9)


# --- The compiled loops against plain references ------------------------------------------


def brute_force_rectangle(points: np.ndarray, axis: np.ndarray) -> float:
    """The minimum-area rectangle around ``points`` seen along ``axis``, times their height:
    a 2D hull (scipy) and a rectangle on each of its edges."""
    axis = axis / np.linalg.norm(axis)
    e1 = np.cross(axis, np.eye(3)[np.argmin(np.abs(axis))])
    e1 /= np.linalg.norm(e1)
    flat = points @ np.stack([e1, np.cross(axis, e1)], axis=1)
    outline = flat[ConvexHull(flat).vertices]
    u = np.roll(outline, -1, axis=0) - outline
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    area = np.ptp(outline @ u.T, axis=0) * np.ptp(outline @ v.T, axis=0)
    return float(area.min() * np.ptp(points @ axis))


@pytest.mark.parametrize("seed", range(6))
def test_rectangles_around_the_hull_are_the_smallest_for_every_axis(seed):
    # The compiled search (silhouette edges of the 3D hull) against scipy's 2D hull of the
    # projection, on random clouds and axes: the same volume, and a frame that holds it.
    from boxgrasp.mvbb import _Hull

    rng = np.random.default_rng(seed)
    points = rng.normal(size=(200, 3)) * rng.uniform(0.01, 0.2, 3)
    hull = _Hull(points)
    axes = rng.normal(size=(25, 3))
    volumes, rotations = hull.fit_around(axes)
    expected = [brute_force_rectangle(points, a) for a in axes]
    assert np.allclose(volumes, expected, rtol=1e-9)
    for volume, rotation, axis in zip(volumes, rotations, axes, strict=True):
        assert np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(rotation), 1)
        assert np.allclose(rotation[:, 2], axis / np.linalg.norm(axis))
        assert np.isclose(np.prod(np.ptp(points @ rotation, axis=0)), volume, rtol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_rectangles_passed_over_could_not_be_among_the_smallest(seed):
    # With keep, the search passes over an axis whose outline area times height already
    # exceeds the keep-th smallest volume so far: every other axis gets the volume and frame
    # of the full search, bit for bit, each one passed over a volume above the keep smallest,
    # and the keep smallest (of these and the volume known before) are the same, in order.
    from boxgrasp.mvbb import MIN_EXTENT, _edge_axes, _Hull, _rectangles

    rng = np.random.default_rng(seed)
    count = int(rng.choice([12, 40, 400]))
    points = rng.normal(size=(count, 3)) * rng.uniform(0.005, 0.2, 3)
    hull = _Hull(points)
    axes = np.concatenate([rng.normal(size=(30, 3)), _edge_axes(hull.edges)])
    arrays = (hull.normals, hull.facets, hull.edges, hull.ends, hull.sample, hull.vertices)
    full, frames = _rectangles(axes, *arrays, MIN_EXTENT, hull.facet_areas, np.inf, 0)
    known = float(np.quantile(full, 0.3))
    for keep in (1, 2, 3):
        volumes, rotations = _rectangles(axes, *arrays, MIN_EXTENT, hull.facet_areas, known,
                                         keep)
        searched = np.isfinite(volumes)
        assert np.array_equal(volumes[searched], full[searched])
        assert np.array_equal(rotations[searched], frames[searched])
        every = np.sort(np.append(full, known))
        assert (full[~searched] > every[keep - 1]).all()
        assert np.array_equal(np.sort(np.append(volumes, known))[:keep], every[:keep])
        if keep == 1:
            assert (~searched).any()  # the search is cut short, not only kept


def test_rectangles_of_a_sample_too_small_for_a_hull():
    # Four points (no 3D hull): every pair is an edge; one point: a frame of any side.
    from boxgrasp.mvbb import _Hull

    square = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.05, 0], [0, 0.05, 0.0]])
    volumes, rotations = _Hull(square).fit_around(np.array([[0.0, 0.0, 1.0], [1.0, 0, 0]]))
    assert np.allclose(volumes, [0.1 * 0.05 * MIN_EXTENT, 0.05 * MIN_EXTENT * 0.1])
    assert np.allclose(rotations[1][:, 2], [1, 0, 0])
    volumes, rotations = _Hull(square[:1]).fit_around(np.array([[0.0, 0.0, 1.0]]))
    assert np.allclose(volumes, [MIN_EXTENT**3]) and np.allclose(rotations[0][:, 2], [0, 0, 1])


@pytest.mark.parametrize("seed", range(4))
def test_extreme_sample_keeps_each_cells_lowest_and_highest_point(seed):
    # A plain loop over the points and cells: per grid, the points with the least and the
    # greatest quantised coordinate in each cell (ties: the lowest index for the least, the
    # highest for the greatest: the packed key's order).
    from boxgrasp.mvbb import _extreme_sample

    rng = np.random.default_rng(seed)
    local = np.ascontiguousarray((rng.normal(size=(500, 3)) * [0.1, 0.05, 0.02]).T)
    local[:, 7] = local[:, 3]  # a duplicate point
    cells = 6
    lower, span = local.min(axis=1), np.ptp(local, axis=1)
    unit = (local - lower[:, None]) / span[:, None]
    cell = (unit * (cells * (1 - 1e-9))).astype(int)
    level = (unit * ((1 << 26) - 1)).astype(np.int64)
    expected = set()
    for c in range(3):
        a, b = (c + 1) % 3, (c + 2) % 3
        for key in {(i, j) for i, j in zip(cell[a], cell[b], strict=True)}:
            members = np.flatnonzero((cell[a] == key[0]) & (cell[b] == key[1]))
            top = level[c, members]
            expected.add(members[len(top) - 1 - np.argmax(top[::-1])])  # the last of ties
            expected.add(members[np.argmin(top)])  # the first of ties
    got = _extreme_sample(local, cells)
    assert list(got) == sorted(expected)


def _hull_checks(points, simplices, neighbours, normals, tolerance):
    """A closed outward-oriented simplicial hull of ``points``: each facet's neighbour
    opposite corner j shares the other two corners; every point lies under every facet."""
    for f, corners in enumerate(simplices):
        for j in range(3):
            shared = {corners[(j + 1) % 3], corners[(j + 2) % 3]}
            assert shared <= set(simplices[neighbours[f, j]]) and neighbours[f, j] != f
    offsets = np.einsum("fk,fk->f", normals, points[simplices[:, 0]])
    assert (points @ normals.T - offsets <= tolerance).all()
    assert np.allclose(np.linalg.norm(normals, axis=1), 1)


@pytest.mark.parametrize("seed", range(8))
def test_quickhull_is_qhulls_hull(seed):
    # The compiled quickhull against Qhull on anisotropic random clouds of 5–600 points:
    # the same vertices, the same volume, facets that close the hull with every point inside.
    from boxgrasp.mvbb import _quickhull

    rng = np.random.default_rng(seed)
    for _ in range(10):
        points = (rng.normal(size=(int(rng.integers(5, 600)), 3)) * rng.uniform(1e-3, 0.2, 3)
                  + rng.normal(size=3))
        reference = ConvexHull(points)
        for merge in (False, True):  # no point within the tolerance of a facet: the same
            simplices, neighbours, normals, volume = _quickhull(points, merge)
            assert len(simplices) == len(reference.simplices)
            assert set(simplices.ravel()) == set(reference.vertices)
            assert volume == pytest.approx(reference.volume, rel=1e-9)
            _hull_checks(points, simplices, neighbours, normals, 1e-12)


def _point_on_an_edge(seed: int) -> np.ndarray:
    """A random cloud and one point more, within 1e-9 m of one of its hull's edges (off it
    in the plane of one facet beside it, towards the other) and 2e-12 m above that facet: a
    depth camera's points lie on rows, and its views give such points."""
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(300, 3)) * [0.06, 0.015, 0.015]
    hull = ConvexHull(points)
    f, k = rng.integers(len(hull.simplices)), rng.integers(3)
    a, b = hull.simplices[f][(k + 1) % 3], hull.simplices[f][(k + 2) % 3]
    beside, other = hull.equations[f, :3], hull.equations[hull.neighbors[f][k], :3]
    line = points[b] - points[a]
    off = np.cross(beside, line)
    off *= np.sign(off @ other) / np.linalg.norm(off)
    point = points[a] + rng.uniform(0.2, 0.8) * line + 1e-9 * off + 2e-12 * beside
    return np.vstack([points, point])


def test_quickhull_takes_a_point_on_a_hull_edge():
    # Without merge, the facet such a point makes on the edge is a sliver with no usable
    # normal and the hull fails its convexity check (the decomposition's hulls of 2 of 18
    # household views went to Qhull for it); _hull_facets tries again with merge, and its
    # hull is Qhull's: the same vertices and volume, closed, every point inside.
    from boxgrasp.mvbb import _hull_facets, _quickhull

    declined = 0
    for seed in range(24):
        points = _point_on_an_edge(seed)
        simplices, neighbours, normals, volume = _hull_facets(points)
        _hull_checks(points, simplices, neighbours, normals, 1e-10)
        if len(_quickhull(points, False)[0]):
            continue  # it passed without merge: that hull is kept, bit for bit
        declined += 1
        reference = ConvexHull(points)
        assert set(simplices.ravel()) == set(reference.vertices)
        assert volume == pytest.approx(reference.volume, rel=1e-9)
    assert declined >= 12  # the case is made, not missed


def test_quickhull_of_points_on_a_grid_and_of_a_flat_sample():
    # Many points on each facet's plane (a lattice in a cube): the eight corners and a closed
    # hull of the cube's volume. A flat sample has no 3D hull: no facets, and _Hull falls
    # back to Qhull's joggled hull, whose volume is ~0.
    from boxgrasp.mvbb import _Hull, _quickhull

    lattice = np.stack(np.meshgrid(*[np.linspace(0, 0.1, 5)] * 3), axis=-1).reshape(-1, 3)
    simplices, neighbours, normals, volume = _quickhull(lattice, False)
    assert volume == pytest.approx(1e-3, rel=1e-12)
    corners = lattice[np.unique(simplices)]
    assert len(corners) == 8 and set(np.round(corners.ravel(), 12)) == {0.0, 0.1}
    _hull_checks(lattice, simplices, neighbours, normals, 1e-12)
    flat = lattice.copy()
    flat[:, 2] = 0.02
    assert len(_quickhull(flat, False)[0]) == 0 and len(_quickhull(flat, True)[0]) == 0
    hull = _Hull(flat)
    assert hull.volume == pytest.approx(0, abs=1e-12) and len(hull.vertices) >= 4


def test_the_compiled_hull_search_is_its_steps_one_by_one():
    # search_hull's one compiled call against its steps called one by one (the principal
    # frame, the product with numpy, the extreme sample, _Hull): the same frame and the same
    # hull to the bit, on clouds of 1 to 40,000 points (a stride over 32,768), a flat one and
    # a handful of points (the fallbacks).
    from boxgrasp.mvbb import (
        SAMPLE_GRID,
        SEARCH_POINTS,
        _extreme_sample,
        _Hull,
        principal_axes,
        search_hull,
    )

    rng = np.random.default_rng(5)
    clouds = [rng.normal(size=(n, 3)) * rng.uniform(1e-3, 0.2, 3) + rng.normal(size=3)
              for n in (1, 3, 4, 6, 9, 40, 700, 5000, 40_000)]
    flat = rng.normal(size=(300, 3))
    flat[:, 2] = 0.5
    clouds.append(flat)
    for points in clouds:
        columns = np.ascontiguousarray(points.T)
        frame, hull = search_hull(columns)
        reference_frame = principal_axes(columns)
        stride = max(1, columns.shape[1] // SEARCH_POINTS)
        local = reference_frame.T @ (columns[:, ::stride] if stride > 1 else columns)
        reference = _Hull(local[:, _extreme_sample(local, SAMPLE_GRID)].T)
        np.testing.assert_array_equal(frame, reference_frame)
        assert hull.volume == reference.volume
        for name in ("sample", "vertices", "edges", "ends", "facets", "normals"):
            np.testing.assert_array_equal(getattr(hull, name), getattr(reference, name), name)


def test_the_hulls_axes_are_numpys_facet_areas_and_edge_crosses():
    # The compiled facet areas and edge axes against the numpy they replace, to the bit: the
    # largest facets in the same order, the same axes in the same order; on random hulls,
    # on a cube's lattice (equal facets), and on hulls of a handful of points.
    from boxgrasp.mvbb import _edge_axes, _facet_areas, _Hull, cross

    rng = np.random.default_rng(3)
    lattice = np.stack(np.meshgrid(*[np.linspace(0, 0.1, 5)] * 3), axis=-1).reshape(-1, 3)
    samples = [lattice] + [rng.normal(size=(int(rng.integers(5, 400)), 3))
                           * rng.uniform(1e-3, 0.2, 3) for _ in range(12)]
    samples += [rng.normal(size=(n, 3)) * 0.05 for n in (5, 6, 9, 12)]
    for sample in samples:
        hull = _Hull(sample)
        a, b, c = (hull.sample[hull.simplices[:, i]] for i in range(3))
        area = np.linalg.norm(cross(b - a, c - a), axis=1)
        np.testing.assert_array_equal(_facet_areas(hull.sample, hull.simplices), area)
        np.testing.assert_array_equal(hull.large_facet_normals(8),
                                      hull.normals[np.argsort(area)[::-1][:8]])
        edges = hull.edges[np.linalg.norm(hull.edges, axis=1) > 1e-12]
        i, j = np.triu_indices(len(edges), 1)
        axes = np.concatenate([edges, cross(edges[i], edges[j])])
        np.testing.assert_array_equal(_edge_axes(np.ascontiguousarray(hull.edges)),
                                      axes[np.linalg.norm(axes, axis=1) > 1e-12])
    # Zero-length and parallel edges are left out, as numpy's masks leave them out.
    edges = np.array([[1.0, 0, 0], [0, 0, 0], [2.0, 0, 0], [0, 1.0, 0]])
    np.testing.assert_array_equal(_edge_axes(edges), [[1, 0, 0], [2, 0, 0], [0, 1, 0],
                                                      [0, 0, 1], [0, 0, 2]])


@pytest.mark.parametrize("seed", range(4))
def test_principal_axes_are_the_scatters_eigenvectors(seed):
    from boxgrasp.mvbb import principal_axes

    rng = np.random.default_rng(seed)
    rotation = Rotation.random(random_state=seed).as_matrix()
    columns = np.ascontiguousarray((rng.normal(size=(3000, 3)) * [0.3, 0.1, 0.02]) @ rotation.T
                                   + rng.normal(size=3)).T
    for stride_points in (8192, 500):
        frame = principal_axes(columns, max_points=stride_points)
        sample = columns[:, ::max(1, columns.shape[1] // stride_points)]
        centred = sample - sample.mean(axis=1, keepdims=True)
        values, vectors = np.linalg.eigh(centred @ centred.T)
        assert np.allclose(np.abs(np.sum(frame * vectors[:, ::-1], axis=0)), 1, atol=1e-9)
        assert np.isclose(np.linalg.det(frame), 1) and np.allclose(frame.T @ frame, np.eye(3))


def _fit_hull_in_numpy(columns, frame, hull):
    """Steps 3–6 of :mod:`boxgrasp.mvbb` written out in numpy (the compiled fit's reference)."""
    from boxgrasp.mvbb import REFINE_GAIN, _canonical, _directions

    volumes, rotations = hull.fit_around(np.concatenate(
        [_directions(1), hull.large_facet_normals(8), hull.edge_axes()]))
    volumes = np.append(volumes, np.prod(np.maximum(np.ptp(hull.vertices, axis=0), MIN_EXTENT)))
    rotations = np.concatenate([rotations, np.eye(3)[None]])
    starts = np.argsort(volumes, kind="stable")[:2]
    volume, rotation = volumes[starts], rotations[starts]
    for _ in range(3):
        refits, frames = hull.fit_around(rotation.transpose(0, 2, 1).reshape(-1, 3))
        refits, frames = refits.reshape(-1, 3), frames.reshape(-1, 3, 3, 3)
        k = np.argmin(refits, axis=1)
        better = refits[np.arange(len(k)), k] < volume * (1 - REFINE_GAIN)
        if not better.any():
            break
        volume = np.where(better, refits[np.arange(len(k)), k], volume)
        rotation = np.where(better[:, None, None], frames[np.arange(len(k)), k], rotation)
    frames = (frame @ rotation[int(np.argmin(volume))], frame)
    local = np.concatenate(frames, axis=1).T @ columns
    lower, upper = local.min(axis=1), local.max(axis=1)
    sizes = np.maximum(upper - lower, MIN_EXTENT)
    i = 3 if np.prod(sizes[3:]) < np.prod(sizes[:3]) else 0
    return _canonical(lower[i:i + 3], upper[i:i + 3], frames[i // 3])


@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_fit_is_the_fit_written_in_numpy(seed):
    # The fit's compiled call (one kernel calling the rectangle search) against the same steps
    # in numpy, on boxes, random clouds and the duck: the same box to rounding.
    from boxgrasp.mvbb import fit_hull, search_hull

    rng = np.random.default_rng(seed)
    duck = load_mesh("paper_duck")
    clouds = [surface_box(rng)[0], interior_box(rng)[0],
              rng.normal(size=(int(rng.integers(50, 3000)), 3)) * rng.uniform(0.01, 0.2, 3),
              surface_points(duck, 3000, seed=seed)]
    for points in clouds:
        columns = np.ascontiguousarray(points.T)
        frame, hull = search_hull(columns)
        box, reference = fit_hull(columns, frame, hull), _fit_hull_in_numpy(columns, frame, hull)
        assert np.allclose(box.rotation, reference.rotation, atol=1e-12)
        assert np.allclose(box.center, reference.center, atol=1e-12)
        assert np.allclose(box.extents, reference.extents, atol=1e-12)


def test_a_boxs_frame_of_its_own_is_the_same_box_in_one_frame_for_all_its_frames():
    # Any of a box's 24 frames (axes permuted, turned) gives the same canonical frame: the
    # same corners, extents longest first, the first two axes to the fixed side, right-handed;
    # an upright box (keep_third) keeps its third axis.
    from itertools import permutations

    from boxgrasp.mvbb import _SIDE, _canonical

    rng = np.random.default_rng(3)
    for _ in range(20):
        rotation = Rotation.random(random_state=rng).as_matrix()
        lower = rng.normal(size=3)
        upper = lower + rng.uniform(0.01, 0.2, 3)
        boxes = []
        for order in permutations(range(3)):
            for signs in np.array(np.meshgrid(*[[-1, 1]] * 3)).T.reshape(-1, 3):
                frame = rotation[:, order] * signs
                if np.linalg.det(frame) < 0:
                    continue
                lo, hi = lower[list(order)] * signs, upper[list(order)] * signs
                boxes.append(_canonical(np.minimum(lo, hi), np.maximum(lo, hi), frame))
        assert len(boxes) == 24
        first = boxes[0]
        assert (np.diff(first.extents) <= 0).all()
        assert (first.rotation[:, :2].T @ _SIDE >= 0).all()
        assert np.isclose(np.linalg.det(first.rotation), 1)
        for box in boxes[1:]:
            assert np.allclose(box.rotation, first.rotation, atol=1e-12)
            assert np.allclose(box.center, first.center, atol=1e-12)
            assert np.allclose(box.extents, first.extents, atol=1e-12)
        upright = _canonical(lower, upper, rotation, keep_third=True)
        assert np.allclose(upright.rotation[:, 2], rotation[:, 2])
        assert upright.extents[0] >= upright.extents[1]
        assert np.allclose(upright.center, first.center) and np.isclose(upright.volume,
                                                                          first.volume)


def _canonical_in_python(lower, upper, rotation, keep_third):
    """The canonical frame as it was written in Python floats (the compiled one's reference)."""
    from boxgrasp.mvbb import _SIDE

    lower, upper = [float(v) for v in lower], [float(v) for v in upper]
    axes = rotation.T.tolist()
    count = 2 if keep_third else 3
    order = sorted(range(count), key=lambda k: lower[k] - upper[k]) + list(range(count, 3))
    axes, lower, upper = ([axes[k] for k in order], [lower[k] for k in order],
                          [upper[k] for k in order])

    def turn(k):
        axes[k] = [-v for v in axes[k]]
        lower[k], upper[k] = -upper[k], -lower[k]

    for k in [0] if keep_third else [0, 1]:
        if sum(a * s for a, s in zip(axes[k], _SIDE, strict=True)) < 0:
            turn(k)
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = axes
    if a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0) < 0:
        turn(1 if keep_third else 2)
    return np.array(lower), np.array(upper), np.array(axes).T


def test_the_compiled_canonical_frame_is_the_python_one():
    # Random frames (either handedness) and bounds, with tied extents among them: the same
    # bounds and axes to the bit, with and without keep_third.
    from boxgrasp.mvbb import _SIDE, _canonical_kernel

    rng = np.random.default_rng(6)
    for trial in range(300):
        rotation = Rotation.random(random_state=trial).as_matrix()
        if trial % 2:
            rotation[:, 2] *= -1
        lower = rng.uniform(-0.1, 0, 3)
        upper = lower + (rng.integers(1, 3, 3) * 0.01 if trial % 3 == 0
                         else rng.uniform(0.001, 0.1, 3))
        for keep in (False, True):
            got = _canonical_kernel(lower, upper, np.ascontiguousarray(rotation), keep,
                                    np.array(_SIDE))
            for a, b in zip(got, _canonical_in_python(lower, upper, rotation, keep),
                            strict=True):
                np.testing.assert_array_equal(a, b)
