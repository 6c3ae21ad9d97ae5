"""Properties of the plant generator (leafprobe/sim/plants.py) over many seeds."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from leafprobe.errors import ConfigError
from leafprobe.sim.physiology import STATES
from leafprobe.sim.plants import _MAX_LEAVES, PLANT_KINDS, Part, generate_plant

SEEDS = st.integers(min_value=0, max_value=2**31 - 1)
PROPS = settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def leaf_intersections(plant) -> list[tuple[int, int]]:
    """Pairs of leaves whose meshes cross: any edge of one leaf passes through a face of another.

    Exact for triangle meshes in general position (two surfaces that cross have an edge of one
    through a face of the other); independent of the generator's own clearance rule.
    """
    mesh, lid = plant.mesh, plant.face_leaf_id
    leaf_faces = np.flatnonzero(lid >= 0)
    leaves = mesh.submesh([leaf_faces], append=True, repair=False)
    sub_lid = lid[leaf_faces]
    edges = leaves.edges_unique
    v = leaves.vertices
    # the leaf of each edge (any face holding it)
    edge_face = leaves.faces_unique_edges
    edge_leaf = np.full(len(edges), -1)
    for k in range(3):
        edge_leaf[edge_face[:, k]] = sub_lid
    origins = v[edges[:, 0]]
    vec = v[edges[:, 1]] - origins
    length = np.linalg.norm(vec, axis=1)
    ray = trimesh.ray.ray_pyembree.RayMeshIntersector(leaves)
    locs, ray_idx, tri_idx = ray.intersects_location(origins, vec / length[:, None], multiple_hits=True)
    dist = np.linalg.norm(locs - origins[ray_idx], axis=1)
    other = sub_lid[tri_idx] != edge_leaf[ray_idx]
    cross = other & (dist < length[ray_idx] - 1e-9)
    return sorted({tuple(sorted((int(edge_leaf[r]), int(sub_lid[t])))) for r, t in zip(ray_idx[cross], tri_idx[cross])})


def check_plant(plant) -> None:
    n = len(plant.leaves)
    assert [leaf.id for leaf in plant.leaves] == list(range(n))
    assert set(np.unique(plant.face_leaf_id)) == set(range(-1, n))
    # leaf faces are labelled LEAF, and only they have a leaf id
    assert np.all((plant.face_part == Part.LEAF) == (plant.face_leaf_id >= 0))
    fn = plant.mesh.face_normals
    for leaf in plant.leaves:
        normal = np.asarray(leaf.normal)
        assert abs(np.linalg.norm(normal) - 1) < 1e-9
        sel = plant.face_leaf_id == leaf.id
        lm = plant.leaf_mesh(leaf.id)
        # the centroid is a point of the leaf surface ...
        d_surface = np.min(np.linalg.norm(lm.vertices - leaf.centroid_m, axis=1))
        assert d_surface < 1e-9
        # ... away from its margin: farther than a quarter of the equivalent radius
        boundary = lm.vertices[np.unique(lm.edges[trimesh.grouping.group_rows(lm.edges_sorted, require_count=1)])]
        r_eq = np.sqrt(leaf.area_m2 / np.pi)
        assert np.min(np.linalg.norm(boundary - leaf.centroid_m, axis=1)) > 0.25 * r_eq
        # the normal points out of the upper side: faces near the centroid agree with it
        near = sel & (np.linalg.norm(plant.mesh.triangles_center - leaf.centroid_m, axis=1) < 0.2 * r_eq)
        assert near.sum() >= 3
        assert np.all(fn[near] @ normal > 0.85)
        # and the whole blade's upper side faces the same way on average
        area_normal = (fn[sel] * plant.mesh.area_faces[sel, None]).sum(axis=0)
        assert area_normal @ normal > 0.8 * np.linalg.norm(area_normal)
        assert leaf.area_m2 == pytest.approx(plant.mesh.area_faces[sel].sum(), rel=1e-9)
        assert 2e-5 < leaf.area_m2 < 6e-3
        assert leaf.physiology["state"] in STATES and leaf.physiology["history"]["name"] == leaf.physiology["state"]
    assert leaf_intersections(plant) == []
    # inside the plant keep-out cylinder and in the cameras' height band
    c = np.array([leaf.centroid_m for leaf in plant.leaves])
    assert np.all(np.hypot(c[:, 0] - plant.center_m[0], c[:, 1] - plant.center_m[1]) < 0.15)
    assert np.all((c[:, 2] > plant.base_z_m + 0.005) & (c[:, 2] < plant.base_z_m + 0.20))
    leaf_v = plant.mesh.vertices[np.unique(plant.mesh.faces[plant.face_leaf_id >= 0])]
    assert np.all(np.hypot(leaf_v[:, 0] - plant.center_m[0], leaf_v[:, 1] - plant.center_m[1]) < 0.15)


@pytest.mark.parametrize("kind", PLANT_KINDS)
@PROPS
@given(seed=SEEDS)
def test_plant_properties(kind, seed):
    """Every plant kind, over seeds: the invariants of :func:`check_plant`."""
    check_plant(generate_plant(kind, seed=seed))


def test_rosette_is_low_and_crowded_seedling_has_a_young_pair_at_each_tip():
    """A rosette's leaves sit low, around the axis, older (outer) ones larger, except the two to
    four small cauline leaves along a bolting stem (seeds 0 and 2 bolt); a seedling carries a pair
    of small young leaves close together at the top of each stem."""
    cauline_seen = 0
    for seed in range(3):
        ros = generate_plant("rosette", seed=seed)
        c_all = np.array([leaf.centroid_m for leaf in ros.leaves])
        high = c_all[:, 2] >= ros.base_z_m + 0.06
        if high.any():
            cauline = np.flatnonzero(high)
            assert 2 <= len(cauline) <= 4 and cauline.min() == len(ros.leaves) - len(cauline)  # the youngest
            stem_pts = ros.mesh.triangles_center[ros.face_part == Part.STEM]
            for i in cauline:
                assert ros.leaves[i].area_m2 < 2e-4
                # on the inflorescence: a stem within a leaf's length of the blade's centre
                assert np.min(np.linalg.norm(stem_pts - c_all[i], axis=1)) < 0.02
            cauline_seen += len(cauline)
        c = c_all[~high]
        area = np.array([leaf.area_m2 for leaf in ros.leaves])[~high]
        r = np.hypot(c[:, 0] - ros.center_m[0], c[:, 1] - ros.center_m[1])
        assert np.corrcoef(r, area)[0, 1] > 0.3  # the large leaves are the outer ones
        assert area[: len(area) // 3].mean() > 2 * area[-(len(area) // 3):].mean()
        if seed == 2:
            assert cauline_seen >= 4
        seed_pl = generate_plant("seedling", seed=seed, leaves=6)
        c = np.array([leaf.centroid_m for leaf in seed_pl.leaves])
        area = np.array([leaf.area_m2 for leaf in seed_pl.leaves])
        top = int(np.argmax(c[:, 2]))
        # the highest leaf is a small young one, with its small partner close by
        small = area < 0.35 * area.max()
        assert small[top]
        d = np.linalg.norm(c - c[top], axis=1)
        assert np.any(small & (d > 0) & (d < 0.04))


@pytest.mark.parametrize("kind, n_vertices, vertex_sum", [
    ("pilea", 7739, 3607.442690308903), ("chenopodium", 7413, 3544.7414688807444)])
def test_existing_kinds_unchanged_by_new_kinds(kind, n_vertices, vertex_sum):
    """pilea and chenopodium seed 0 are the meshes they were before rosette and seedling were
    added (other tests and benchmarks rely on them)."""
    plant = generate_plant(kind, seed=0)
    assert len(plant.mesh.vertices) == n_vertices
    assert float(plant.mesh.vertices.sum()) == pytest.approx(vertex_sum, abs=1e-9)


@settings(max_examples=4, deadline=None)
@given(seed=SEEDS, kind=st.sampled_from(PLANT_KINDS), leaves=st.integers(1, 14))
def test_leaf_count_is_respected(seed, kind, leaves):
    leaves = min(leaves, _MAX_LEAVES[kind])
    plant = generate_plant(kind, seed=seed, leaves=leaves)
    assert len(plant.leaves) == leaves
    check_plant(plant)


def test_detects_intersection():
    """The intersection check itself finds two crossing leaves."""
    plant = generate_plant("pilea", seed=3, leaves=2)
    assert leaf_intersections(plant) == []
    v = plant.mesh.vertices.copy()
    sel = np.unique(plant.mesh.faces[plant.face_leaf_id == 1])
    shift = np.asarray(plant.leaves[0].centroid_m) - np.asarray(plant.leaves[1].centroid_m)
    v[sel] += shift + [0.0, 0.0, 0.0005]  # leaf 1 moved onto leaf 0, tilted differently
    plant.mesh = trimesh.Trimesh(v, plant.mesh.faces, process=False)
    assert leaf_intersections(plant) == [(0, 1)]


def test_seeded_and_reproducible():
    a = generate_plant("pilea", seed=5)
    b = generate_plant("pilea", seed=5)
    c = generate_plant("pilea", seed=6)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert [leaf.physiology for leaf in a.leaves] == [leaf.physiology for leaf in b.leaves]
    assert a.mesh.vertices.shape != c.mesh.vertices.shape or not np.allclose(a.mesh.vertices, c.mesh.vertices)


def test_states_are_mixed():
    for seed in range(3):
        plant = generate_plant("chenopodium", seed=seed)
        states = {leaf.physiology["state"] for leaf in plant.leaves}
        assert {"dark-acclimated", "high-light"} <= states <= set(STATES)


def test_placement_follows_center_and_base():
    a = generate_plant("pilea", seed=1)
    b = generate_plant("pilea", seed=1, center_m=(0.375, 0.35), base_z_m=-0.215)
    ca = np.array([leaf.centroid_m for leaf in a.leaves])
    cb = np.array([leaf.centroid_m for leaf in b.leaves])
    np.testing.assert_allclose(cb - ca, np.tile([0, 0, 0.1], (len(ca), 1)), atol=1e-12)
    assert b.floor_z_m == pytest.approx(a.floor_z_m + 0.1)
    # pot rim at base_z_m
    pot = b.mesh.vertices[np.unique(b.mesh.faces[b.face_part == Part.POT])]
    assert pot[:, 2].max() == pytest.approx(-0.215)


def test_pilea_is_peltate_chenopodium_decreases_to_tip():
    plant = generate_plant("pilea", seed=2)
    stem = plant.mesh.vertices[np.unique(plant.mesh.faces[plant.face_part == Part.STEM])]
    for leaf in plant.leaves:  # a petiole reaches under the middle of every blade
        d = np.linalg.norm(stem - (np.asarray(leaf.centroid_m) - 0.0015 * np.asarray(leaf.normal)), axis=1)
        assert d.min() < 0.0025
    cheno = generate_plant("chenopodium", seed=2, leaves=8)
    z = np.array([leaf.centroid_m[2] for leaf in cheno.leaves])
    area = np.array([leaf.area_m2 for leaf in cheno.leaves])
    top = np.argsort(z)[-2:]
    assert area[top].max() < np.median(area)  # small young leaves near the tip


@pytest.mark.parametrize("kwargs, match", [
    ({"kind": "rose", "seed": 0}, "unknown plant type 'rose'"),
    ({"kind": "pilea", "seed": 0, "leaves": 0}, "between 1 and 20 for pilea"),
    ({"kind": "pilea", "seed": 0, "leaves": 21}, "between 1 and 20 for pilea"),
    ({"kind": "chenopodium", "seed": 0, "leaves": 31}, "between 1 and 30 for chenopodium"),
])
def test_bad_arguments(kwargs, match):
    kind = kwargs.pop("kind")
    with pytest.raises(ConfigError, match=match):
        generate_plant(kind, **kwargs)
