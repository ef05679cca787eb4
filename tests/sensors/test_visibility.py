"""The scannable-voxel rule (sensors/visibility.py) on the potted plant (pockets under its rim, a
solid base on the ground) against independent references: trimesh's ray caster on the voxel cubes
plus the ground for the line of sight, the physics collision check on rasterized placements for
the reachable poses, and the geometry of the base."""

import dataclasses

import numpy as np
import pytest
import trimesh

from octovox_jax.scenes import builder, voxelize
from octovox_jax.scenes.bank import OBJECT0
from octovox_jax.sensors import visibility
from octovox_jax.sensors.raycast import RayConfig

ASSET = "pottedplant"
CFG = visibility.VisibilityConfig.make(spacing=0.5)
EPS = RayConfig().eps


@pytest.fixture(scope="module")
def setup():
    vox = voxelize.voxelize_asset(ASSET)
    grid = vox.index_grid()
    prober = visibility.Prober(grid[None], vox.origin[None], np.array([vox.pitch]), CFG)
    seen, witness = prober.scannable(0)
    poses = visibility.pose_lattice(grid, vox.origin, vox.pitch, CFG)
    return vox, grid, prober, seen, witness, poses


def _oracle_mesh(vox: voxelize.AssetVoxels) -> tuple[trimesh.Trimesh, int]:
    """The shell voxels as cubes plus a large ground square at z = 0 (its 2 faces come last)."""
    cubes = [trimesh.creation.box(extents=[vox.pitch] * 3).apply_translation(c) for c in vox.points]
    ground = trimesh.Trimesh(
        vertices=[[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]],
        faces=[[0, 1, 2], [0, 2, 3]],
    )
    mesh = trimesh.util.concatenate(cubes + [ground])
    return mesh, len(mesh.faces) - 2


def _trimesh_seen(mesh, n_obj_faces, pitch, origins, targets) -> np.ndarray:
    """First hit of the segment origin -> target (extended by a pitch) on a voxel cube, within
    1.5 pitches of the target: the scanner's rule, by trimesh's ray caster (slow: a few hundred
    rays a second, every triangle is a candidate of an unbounded ray)."""
    d = targets - origins
    dist = np.linalg.norm(d, axis=1)
    tri, ray, loc = mesh.ray.intersects_id(
        origins, d / dist[:, None], multiple_hits=False, return_locations=True
    )
    t = np.linalg.norm(loc - origins[ray], axis=1)
    ok = (tri < n_obj_faces) & (t <= dist[ray] + pitch)
    ok &= np.linalg.norm(loc - targets[ray], axis=1) <= CFG.los_tolerance * pitch
    seen = np.zeros(len(origins), bool)
    seen[ray[ok]] = True
    return seen


def _slab_seen(centres, pitch, origins, targets) -> np.ndarray:
    """The same test by brute force in float64 NumPy: every ray against every voxel cube (slab
    test) and the ground plane; the nearest entry is the first hit. A cube the ray clips over less
    than the caster's ``eps`` (1 mm, the step past faces) does not count: the march skips it."""
    lo, hi = centres - pitch / 2, centres + pitch / 2
    seen = np.zeros(len(origins), bool)
    for s in range(0, len(origins), 1000):
        o, tg = origins[s : s + 1000], targets[s : s + 1000]
        d = tg - o
        dist = np.linalg.norm(d, axis=1)
        u = d / dist[:, None]
        inv = 1.0 / np.where(u == 0, 1e-300, u)
        t1 = (lo[None] - o[:, None]) * inv[:, None]  # [B, N, 3]
        t2 = (hi[None] - o[:, None]) * inv[:, None]
        t_in = np.minimum(t1, t2).max(-1)
        t_out = np.maximum(t1, t2).min(-1)
        t_obj = np.where((t_out - t_in > EPS) & (t_out > 0), np.maximum(t_in, 0), np.inf).min(1)
        t_ground = np.where(u[:, 2] < 0, -o[:, 2] / np.where(u[:, 2] < 0, u[:, 2], -1), np.inf)
        ok = (t_obj < t_ground) & (t_obj <= dist + pitch)
        ok &= np.linalg.norm(o + t_obj[:, None] * u - tg, axis=1) <= CFG.los_tolerance * pitch
        seen[s : s + 1000] = ok
    return seen


def test_slab_oracle_matches_trimesh(setup):
    """The NumPy oracle agrees with trimesh's ray caster on the voxel cubes plus the ground."""
    vox, grid, prober, seen, witness, poses = setup
    rng = np.random.default_rng(3)
    pick = poses[rng.choice(len(poses), 40, replace=False)]
    cen = vox.points
    pi, vi = np.nonzero(visibility.in_reach(cen[None] - pick[:, None], CFG))
    sub = rng.choice(len(pi), 400, replace=False)
    o, t = pick[pi[sub]], cen[vi[sub]]
    mesh, n_obj = _oracle_mesh(vox)
    ref = _trimesh_seen(mesh, n_obj, vox.pitch, o, t)
    got = _slab_seen(cen, vox.pitch, o, t)
    assert 0.2 < ref.mean() < 0.8
    assert np.mean(got == ref) > 0.99


def test_line_of_sight_matches_oracle(setup):
    """Per (pose, voxel) pair in reach from 300 reachable poses: the JAX rule's scanner test
    agrees with the brute-force oracle wherever the ray caster decided the ray."""
    vox, grid, prober, seen, witness, poses = setup
    rng = np.random.default_rng(1)
    pick = poses[rng.choice(len(poses), 300, replace=False)]
    cen = vox.points
    pi, vi = np.nonzero(visibility.in_reach(cen[None] - pick[:, None], CFG))
    jax_seen, resolved = prober.seen(0, pick[pi], cen[vi])
    ref = _slab_seen(cen, vox.pitch, pick[pi], cen[vi])
    assert len(pi) > 50_000 and ref.mean() > 0.2  # many pairs, a good share of them visible
    assert resolved.mean() > 0.97
    agree = (jax_seen == ref)[resolved]
    assert agree.mean() > 0.9998, np.flatnonzero(~agree)[:20]
    # An undecided ray is never seen (as in the scanner).
    assert not jax_seen[~resolved].any()
    # Every voxel the oracle sees from one of these reachable poses is scannable.
    oracle_any = np.zeros(len(cen), bool)
    oracle_any[vi[ref & resolved]] = True
    assert not (oracle_any & ~seen).any()


def test_witness_poses_see_their_voxels(setup):
    """Every scannable voxel comes with a reachable pose from which the oracle sees it too; the
    unscannable ones include pockets under the rim (a real share, not none, not most)."""
    vox, grid, prober, seen, witness, poses = setup
    cen = vox.points
    idx = np.flatnonzero(seen)
    assert 0.03 < 1 - seen.mean() < 0.3
    w = witness[idx]
    assert np.all(w[:, 2] >= CFG.min_height)
    assert visibility.in_reach(cen[idx] - w, CFG).all()
    lattice = {tuple(p) for p in np.round(poses, 6)}
    assert all(tuple(p) in lattice for p in np.round(w, 6))
    ref = _slab_seen(cen, vox.pitch, w, cen[idx])
    assert ref.mean() > 0.99


def test_base_voxels_never_scannable(setup):
    """A voxel of the lowest layer, below the drone's half height, whose 3 x 3 x 3 block of cells
    (its neighbours sideways and two layers up) is all solid: every point of a ray arriving from
    above (poses are at z >= half height) that lies within 1.5 pitches of the centre is inside
    the block, so the ray enters the solid farther out and no pose sees the voxel; the rule agrees,
    from every lattice pose."""
    vox, grid, prober, seen, witness, poses = setup
    solid = vox.solid
    k0 = int(np.argwhere(solid)[:, 2].min())
    base = []
    for i, j in np.argwhere(solid[:, :, k0]):
        block = solid[i - 1 : i + 2, j - 1 : j + 2, k0 : k0 + 3]
        if i >= 1 and j >= 1 and block.shape == (3, 3, 3) and block.all():
            base.append(grid[i, j, k0])
    base = np.asarray(base)
    assert len(base) >= 4 and np.all(vox.points[base, 2] < CFG.min_height)
    assert not seen[base].any()
    # Directly: no lattice pose sees any of them by the scanner's test.
    pi, vi = np.nonzero(visibility.in_reach(vox.points[base][None] - poses[:, None], CFG))
    jax_seen, _ = prober.seen(0, poses[pi], vox.points[base][vi])
    assert len(pi) > 1000 and not jax_seen.any()


def test_reachable_poses_collision_free_in_placements(setup):
    """The clearance bound is placement-free: the asset rasterized like the bank builder at random
    yaws and offsets on a 1 m world grid never touches a capsule at a lattice pose (the physics
    check), while poses that clear the asset only without the bound's slack often do."""
    import jax
    import jax.numpy as jnp

    from octovox_jax.physics.collision import capsule_hits

    vox, grid, prober, seen, witness, poses = setup
    prep = builder._prepare(vox)
    rng = np.random.default_rng(2)
    n, shape = 16, (24, 24, 8)
    yaw = rng.uniform(-np.pi, np.pi, n)
    pos = np.concatenate([12.0 + rng.uniform(0, 1, (n, 2)), np.zeros((n, 1))], 1)
    rows, cells = builder._raster(prep, yaw, pos, np.ones(n), 1.0, shape)
    occ = np.zeros((n,) + shape, np.uint8)
    occ[rows, cells[:, 0], cells[:, 1], cells[:, 2]] = OBJECT0
    occ = jnp.asarray(occ)

    def touches(local):
        """bool[n, P]: capsules at local poses touch the object in each placement."""
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        world = np.stack(
            [
                c * local[None, :, 0] - s * local[None, :, 1] + pos[:, None, 0],
                s * local[None, :, 0] + c * local[None, :, 1] + pos[:, None, 1],
                np.broadcast_to(local[None, :, 2], (n, len(local))),
            ],
            -1,
        )

        def one(layout, p):
            return capsule_hits(
                occ,
                layout,
                p[None],
                pitch=1.0,
                radius=CFG.radius,
                half_segment=CFG.half_segment,
                span=0.0,
            ).solid[0]

        f = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, 0)))
        return np.asarray(f(jnp.arange(n), jnp.asarray(world, jnp.float32)))

    near = poses[np.hypot(poses[:, 0], poses[:, 1]) < 3.0]  # the poses that could touch at all
    assert len(near) > 50
    assert not touches(near).any()
    # The slack matters: lattice points clear of the asset's own cells but within the slack.
    xs = np.arange(-2.5, 2.51, 0.25)
    pts = np.stack(np.meshgrid(xs, xs, [0.75, 1.25], indexing="ij"), -1).reshape(-1, 3)
    runs = visibility._runs(grid, vox.origin, vox.pitch, 1.0)
    tight = dataclasses.replace(CFG, world_pitch=1e-9)
    free = visibility.collision_free(pts, runs, CFG)
    band = pts[visibility.collision_free(pts, runs, tight) & ~free]
    assert len(band) > 20 and touches(band).any(0).mean() > 0.3
