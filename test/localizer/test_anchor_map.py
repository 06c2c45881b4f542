"""Properties of the anchor map: exact points, order independence, removal, restore, guards."""

import dataclasses

import numpy as np
import pytest

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.geometry.rotations import axis_angle_to_matrix
from relformer_ros.geometry.triangulation import project, projection_matrix
from relformer_ros.localizer.geometric.anchor_map import AnchorMap, AnchorView, merge_pending
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.geometric.features import LocalFeatures

CAMERA = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
CFG = GeometryConfig()
TARGET = np.array([0.0, 0.0, 3.5])
CENTRES = [[-0.9, 0.0, 0.0], [-0.3, 0.1, 0.0], [0.3, -0.1, 0.1], [0.9, 0.0, -0.1]]


def _look_at(centre, target=TARGET):
    """world_from_cam of an optical camera at ``centre`` facing ``target`` (world y down)."""
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = centre
    return T


def _world(rng, n=150):
    """(points (n, 3) in a 2 x 1.5 x 1 m box 3–4 m ahead, far-apart ORB descriptors (n, 32))."""
    X = rng.uniform([-1.0, -0.75, 3.0], [1.0, 0.75, 4.0], size=(n, 3))
    return X, rng.integers(0, 256, size=(n, 32), dtype=np.uint8)


def _view(rng, anchor_id, world_from_cam, X, desc, depth_points=None):
    """An anchor seeing the points that project inside its image, in a shuffled keypoint order;
    returns (view, the point index of each keypoint)."""
    uv, depth = project(projection_matrix(CAMERA.K, world_from_cam), X)
    inside = (depth > 0) & (uv >= 0).all(1) & (uv < [CAMERA.width, CAMERA.height]).all(1)
    ids = rng.permutation(np.nonzero(inside)[0])
    features = LocalFeatures("orb", uv[ids].astype(np.float32), desc[ids].copy(), CAMERA)
    return AnchorView(anchor_id, world_from_cam, features, depth_points), ids


def _scene(seed=0, centres=CENTRES):
    rng = np.random.default_rng(seed)
    X, desc = _world(rng)
    views = [_view(rng, i, _look_at(np.asarray(c)), X, desc) for i, c in enumerate(centres)]
    return X, [v for v, _ in views], [ids for _, ids in views]


def _build(views, order, cfg=CFG):
    """The map of ``views`` added in ``order``, each matched to all anchors already in it."""
    m = AnchorMap(cfg)
    for i in order:
        m.add(views[i], [v.id for v in views if v.id in m])
    return m


def _assert_same_map(a, b, atol=1e-9):
    assert sorted(a.ids) == sorted(b.ids)
    assert sorted(a.edges) == sorted(b.edges)
    for key, pairs in a.edges.items():
        np.testing.assert_array_equal(pairs, b.edges[key])
    for i in a.ids:
        np.testing.assert_allclose(a.points(i), b.points(i), atol=atol)  # NaN where NaN
        assert a.neighbours(i) == b.neighbours(i)


def test_points_are_the_true_points():
    X, views, ids = _scene()
    m = _build(views, range(4))
    assert len(m) == 4 and sorted(m.edges) == [(a, b) for a in range(4) for b in range(a + 1, 4)]
    for v, point_ids in zip(views, ids, strict=True):
        pts = m.points(v.id)
        assert pts.shape == (len(v.features), 3)
        finite = np.isfinite(pts[:, 0])
        assert finite.mean() > 0.9 and m.num_points(v.id) == finite.sum()
        # float32 keypoints (~3e-5 px rounding) limit the accuracy: measured 5.1e-7 m at worst
        np.testing.assert_allclose(pts[finite], X[point_ids[finite]], atol=1e-6)
    # edges: (a, b) with a < b, rows (in a, in b) of the same scene point
    for (a, b), pairs in m.edges.items():
        assert a < b and pairs.dtype == np.int32
        np.testing.assert_array_equal(ids[a][pairs[:, 0]], ids[b][pairs[:, 1]])


def test_points_do_not_depend_on_the_order_of_addition():
    _, views, _ = _scene(1)
    first = _build(views, [0, 1, 2, 3])
    for order in ([3, 2, 1, 0], [2, 0, 3, 1]):
        _assert_same_map(first, _build(views, order))


def test_order_independence_survives_an_asymmetric_ratio_test():
    # Lowe's ratio test is one-sided: a feature of anchor 1 that has two near-identical
    # descriptors in anchor 0 fails it from anchor 1's side, while from anchor 0's side its
    # nearest twin passes. The map must match every pair the same way whichever came first.
    rng = np.random.default_rng(2)
    X, desc = _world(rng)
    v0, ids0 = _view(rng, 0, _look_at(np.array(CENTRES[0])), X, desc)
    v1, ids1 = _view(rng, 1, _look_at(np.array(CENTRES[3])), X, desc)
    d0, d1 = v0.features.descriptors.copy(), v1.features.descriptors.copy()
    changed = ids1[:20]
    twins = iter(np.nonzero(~np.isin(ids0, changed))[0])
    for k, p in enumerate(changed):
        # point p: 10 bits off in anchor 1; in anchor 0 a twin 11 bits further off, so from
        # anchor 1's side the best (10) and second (21 - 10 = 11) distances fail the ratio 0.85
        flip = rng.permutation(256)[:21]
        b1, b_twin = np.zeros(256, np.uint8), np.zeros(256, np.uint8)
        b1[flip[:10]] = 1
        b_twin[flip[10:]] = 1
        d1[k] = desc[p] ^ np.packbits(b1)
        d0[next(twins)] = d1[k] ^ np.packbits(b_twin)
    v0 = dataclasses.replace(v0, features=dataclasses.replace(v0.features, descriptors=d0))
    v1 = dataclasses.replace(v1, features=dataclasses.replace(v1.features, descriptors=d1))
    _assert_same_map(_build([v0, v1], [0, 1]), _build([v0, v1], [1, 0]))


def test_remove_leaves_the_map_that_never_had_the_anchor():
    _, views, _ = _scene(3)
    m = _build(views, range(4))
    m.remove(2)
    assert 2 not in m and all(2 not in key for key in m.edges)
    _assert_same_map(m, _build([views[0], views[1], views[3]], range(3)))
    m.remove(2)  # absent: a no-op
    assert len(m) == 3
    m.clear()
    assert len(m) == 0 and not m.edges


def test_restore_round_trip():
    _, views, _ = _scene(4)
    m = _build(views, range(3))
    restored = AnchorMap(CFG)
    sigmas = {i: m.sigmas(i) for i in m.ids}
    restored.restore(views[:3], m.edges, {i: m.points(i) for i in m.ids}, sigmas)
    _assert_same_map(m, restored, atol=0.0)
    for i in m.ids:
        assert np.array_equal(restored.sigmas(i), m.sigmas(i), equal_nan=True)
    # the restored map goes on as the original does
    m.add(views[3], [0, 1, 2])
    restored.add(views[3], [0, 1, 2])
    _assert_same_map(m, restored)
    # stored state that does not fit the views is refused
    points = {i: m.points(i) for i in range(3)}
    sigmas = {i: m.sigmas(i) for i in range(3)}
    edges = {k: v for k, v in m.edges.items() if 3 not in k}
    bad_order = {(1, 0): edges[(0, 1)][:, ::-1]}
    bad_rows = {(0, 1): edges[(0, 1)] + len(views[0].features)}
    for bad_edges in (bad_order, bad_rows, {(0, 7): edges[(0, 1)]}):
        with pytest.raises(ValueError):
            AnchorMap(CFG).restore(views[:3], bad_edges, points, sigmas)
    with pytest.raises(ValueError):
        AnchorMap(CFG).restore(views[:3], edges, {0: points[0], 1: points[1]}, sigmas)
    with pytest.raises(ValueError):
        AnchorMap(CFG).restore(views[:3], edges, {**points, 2: points[2][:-1]}, sigmas)
    with pytest.raises(ValueError):
        AnchorMap(CFG).restore(views[:3], edges, points, {**sigmas, 2: sigmas[2][:-1]})


def test_depth_points_take_priority():
    X, views, ids = _scene(5)
    rng = np.random.default_rng(50)
    n = len(views[0].features)
    depth = X[ids[0]] + rng.normal(scale=0.01, size=(n, 3))  # distinguishable from the truth
    has_depth = rng.random(n) < 0.5
    depth[~has_depth] = np.nan
    with_depth = dataclasses.replace(views[0], depth_points=depth)
    m = AnchorMap(CFG)
    m.add(with_depth, [])  # no neighbours yet: the depth points alone
    np.testing.assert_array_equal(m.points(0)[has_depth], depth[has_depth])
    assert np.isnan(m.points(0)[~has_depth]).all()
    m.add(views[1], [0])
    pts = m.points(0)
    np.testing.assert_array_equal(pts[has_depth], depth[has_depth])
    finite = np.isfinite(pts[:, 0]) & ~has_depth
    assert finite.sum() > 0.8 * (~has_depth).sum()
    np.testing.assert_allclose(pts[finite], X[ids[0][finite]], atol=1e-6)
    # anchor 1 triangulates from keypoints; anchor 0's depth does not enter its points
    finite1 = np.isfinite(m.points(1)[:, 0])
    np.testing.assert_allclose(m.points(1)[finite1], X[ids[1][finite1]], atol=1e-6)


def test_a_short_baseline_gives_no_points():
    # 3 cm apart, points 3–4 m away: the rays meet at 0.56° at most, below the 1.5° minimum
    centres = [[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]]
    _, views, _ = _scene(6, centres)
    m = _build(views, range(2))
    assert (0, 1) in m.edges and len(m.edges[(0, 1)]) > 100  # the matches verify ...
    assert m.num_points(0) == 0 and m.num_points(1) == 0  # ... but triangulate nothing
    # the same pair with a lower angle limit does give points: the angle was the reason
    low = _build(views, range(2), dataclasses.replace(CFG, min_triangulation_angle_deg=0.1))
    assert low.num_points(0) > 100


def test_covisible_skips_anchors_facing_away():
    _, views, _ = _scene(7)
    m = _build(views, range(4))
    away = np.eye(4)
    away[:3, :3] = axis_angle_to_matrix(np.array([0.0, np.radians(100.0), 0.0]))
    side = np.eye(4)
    side[:3, :3] = axis_angle_to_matrix(np.array([0.0, np.radians(70.0), 0.0]))
    m.add(AnchorView(10, away, views[0].features), [])
    m.add(AnchorView(11, side, views[0].features), [])
    query = _look_at(np.array([0.0, 0.0, 0.0]))
    chosen = m.covisible(query, {0: 0.1, 1: 0.9, 10: 1.0, 11: 1.0})
    assert 10 not in chosen and 11 not in chosen
    # the facing ones only, the most similar first (without similarities: the nearest), at most
    # covisible_anchors (5) of them
    assert chosen[0] == 1 and sorted(chosen) == [0, 1, 2, 3]
    assert m.covisible(query, {})[0] == 1
    wide = AnchorMap(dataclasses.replace(CFG, covisible_max_angle_deg=80.0, covisible_anchors=2))
    for i in (0, 11):
        wide.add(AnchorView(i, m.view(i).world_from_cam, views[0].features), [])
    assert wide.covisible(query, {11: 1.0}) == [11, 0]


def test_matches_made_on_a_snapshot_link_only_the_neighbours_still_there():
    """``link`` with matches made before a change: a neighbour removed meanwhile, or replaced
    by another view of its id, gets no edge; the result is the map of a serial add to the
    survivors."""
    _, views, _ = _scene()
    m = _build(views[:3], [0, 1, 2])
    new = dataclasses.replace(views[3], id=10)
    matched = [(m.view(i), m.verified_matches(m.view(i), new)) for i in (0, 1, 2)]
    m.remove(1)
    pending = m.insert(new)
    linked, more = m.link(new.id, matched)
    m.recompute(merge_pending(pending, more))
    assert 1 not in linked and all(1 not in key for key in m.edges)
    serial = _build(views[:3], [0, 1, 2])
    serial.remove(1)
    serial.add(new, [0, 2])
    _assert_same_map(m, serial)
    replaced = _build(views[:3], [0, 1, 2])
    other = dataclasses.replace(views[2], world_from_cam=views[2].world_from_cam.copy())
    replaced.remove(2)
    replaced.add(other, [])
    replaced.insert(new)
    assert 2 not in replaced.link(new.id, matched)[0]


def test_insert_then_link_gives_the_map_of_an_add():
    """The Localizer's change without its lock: ``insert`` puts the view in the map with no
    edges and NaN points (retrievable, nothing triangulated), ``link`` adds the matches made
    after it; with ``recompute`` the map is that of ``add``. A second link, an unknown id or
    a neighbour not older is refused."""
    _, views, _ = _scene()
    m = _build(views[:3], [0, 1, 2])
    new = views[3]
    pending = m.insert(new)
    assert new.id in m and m.neighbours(new.id) == [] and m.num_points(new.id) == 0
    matched = [(m.view(i), m.verified_matches(m.view(i), new)) for i in (0, 1, 2)]
    linked, more = m.link(new.id, matched)
    assert linked == [0, 1, 2]
    m.recompute(merge_pending(pending, more))
    _assert_same_map(m, _build(views, range(4)))
    with pytest.raises(ValueError, match="already linked"):
        m.link(new.id, matched)
    with pytest.raises(ValueError, match="not in the map"):
        m.link(99, matched)
    with pytest.raises(ValueError, match="already in the map"):
        m.insert(new)
    bare = _build(views[:2], [0, 1])
    bare.insert(dataclasses.replace(views[2], id=-1))
    with pytest.raises(ValueError, match="not older"):
        bare.link(-1, [(bare.view(0), matched[0][1])])


@pytest.mark.parametrize("seed", range(4))
def test_covisible_after_adds_and_removals_equals_a_fresh_map(seed):
    """The stacked anchor poses that ``covisible`` ranks are kept up to date by each change;
    after any sequence of them it chooses what a map built afresh from the same views does."""
    rng = np.random.default_rng(seed)
    _, views, _ = _scene(seed)
    features = views[0].features
    m, next_id = AnchorMap(CFG), 0
    for step in range(40):
        if len(m) and rng.random() < 0.35:
            m.remove(int(rng.choice(m.ids)))
        elif rng.random() < 0.05:
            m.clear()
        else:
            centre = rng.uniform(-1.5, 1.5, 3) * [1.0, 0.3, 1.0]
            target = TARGET + rng.normal(0.0, 1.5, 3)
            m.add(AnchorView(next_id, _look_at(centre, target), features), [])
            next_id += 1
        fresh = AnchorMap(CFG)
        for i in m.ids:
            fresh.add(m.view(i), [])
        query = _look_at(rng.uniform(-1.0, 1.0, 3), TARGET)
        similarity = {i: float(rng.random()) for i in m.ids if rng.random() < 0.7}
        assert m.covisible(query, similarity) == fresh.covisible(query, similarity), step


def _chain(views, links):
    """The map of ``views`` added in order, view i matched only to the ids in ``links[i]``."""
    m = AnchorMap(CFG)
    for v in views:
        m.add(v, [i for i in links[v.id] if i in m])
    return m


def test_a_neighbour_too_close_lends_its_own_neighbours_views():
    # anchor 1 stands 3 cm from anchor 0 (too close to triangulate alone, as above); anchor 2,
    # 0.9 m away, is matched to anchor 1 only. Through anchor 1's edge, anchor 0's keypoints
    # still get points, the true ones: the second hop of the tracks
    X, views, ids = _scene(6, [[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.9, 0.0, 0.0]])
    m = _chain(views, {0: [], 1: [0], 2: [1]})
    assert sorted(m.edges) == [(0, 1), (1, 2)]
    finite = np.isfinite(m.points(0)[:, 0])
    assert finite.mean() > 0.8
    np.testing.assert_allclose(m.points(0)[finite], X[ids[0][finite]], atol=1e-6)
    # the points came with anchor 2 (added after anchor 0) and go with it
    m.remove(2)
    assert m.num_points(0) == 0


@pytest.mark.parametrize("seed", range(3))
def test_two_hop_points_after_adds_and_removals_equal_a_map_built_afresh(seed):
    """Each change recomputes only the keypoints whose tracks it touches, two hops away
    included; the result is the map built afresh from the surviving anchors and edges."""
    rng = np.random.default_rng(seed)
    centres = [[x, 0.1 * rng.normal(), 0.1 * rng.normal()] for x in np.linspace(-1.2, 1.2, 7)]
    _, views, _ = _scene(seed, centres)
    links = {i: [i - 1, i - 2] if rng.random() < 0.3 else [i - 1] for i in range(7)}
    m = _chain(views, links)
    alive = list(range(7))
    for gone in rng.permutation(7)[:3]:
        m.remove(int(gone))
        alive.remove(int(gone))
        fresh = _chain([views[i] for i in alive], links)
        _assert_same_map(m, fresh)
        for i in alive:
            assert np.array_equal(np.isnan(m.sigmas(i)), np.isnan(fresh.sigmas(i)))
