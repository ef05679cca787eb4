"""Why objects are not completed: which voxels stay unscanned, and what it takes to see them.

Runs a policy (the scripted controller or uniform random actions) on a scene for a number of
decisions, records the decision at which each voxel was first scanned, and classifies the voxels
that stay unscanned on the objects the policy worked on (at least ``--touched`` of their voxels
scanned) against all scannable voxels:

- outward normal: which of the six faces of the voxel's cell are exposed in the asset's filled
  solid (bottom = -z, top = +z, side = a horizontal face; "edge" = only diagonally exposed);
- height of the voxel centre above the ground (objects stand on z = 0);
- from the visibility lattice (``sensors/visibility.py``, a random subset of ``--poses`` reachable
  poses per asset): the share of reachable poses that see the voxel, and the highest and the
  farthest seeing pose (how low and how close the drone must fly);
- in the layout: the distance from the voxel to the nearest obstacle or other object cell;
- time: decisions from an object's 90 % to its 100 % (completed objects), and the decisions per
  percentage point of the first 90 % against the last 10 %.

Prints a summary and writes it as JSON (``--out``, default under ``benchmarks/results/``).

    python benchmarks/completion_analysis.py --scene island-small --policy scripted
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

import octovox_jax as ov
from octovox_jax.eval.baselines import ScriptedController
from octovox_jax.scenes.bank import OBSTACLE
from octovox_jax.scenes.descriptor import load_scene
from octovox_jax.sensors import visibility as vis

FACES = ("-x", "+x", "-y", "+y", "-z", "+z")


def rollout(env, n_envs: int, steps: int, policy: str, seed: int):
    """Final state and the first-scan decision per voxel (i32[E, K, V], -1 never)."""
    ctrl = jax.vmap(ScriptedController(env))
    step = jax.vmap(env.step)
    scripted = policy == "scripted"

    def run(key):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))
        first = jnp.where(state.pipeline_state.scanned, 0, -1).astype(jnp.int32)

        def body(carry, xs):
            s, first = carry
            k, t = xs
            if scripted:
                act = ctrl(s.pipeline_state)
            else:
                act = jax.random.uniform(k, (n_envs, 4), minval=-1.0, maxval=1.0)
            new = step(s, act)
            ended = s.done > 0  # an ended episode (collision, limit) stays as it ended
            new = jax.tree_util.tree_map(
                lambda a, b: jnp.where(ended.reshape((-1,) + (1,) * (a.ndim - 1)), b, a), new, s
            )
            fresh = new.pipeline_state.scanned & (first < 0)
            return (new, jnp.where(fresh, t + 1, first)), None

        xs = (jax.random.split(k_act, steps), jnp.arange(steps))
        (final, first), _ = jax.lax.scan(body, (state, first), xs)
        return final.pipeline_state, final.done, first

    return jax.device_get(jax.jit(run)(jax.random.PRNGKey(seed)))


def exposed_faces(grid: np.ndarray) -> np.ndarray:
    """bool[N, 6]: per shell voxel (index order), which of its faces touch the outside."""
    solid = ndimage.binary_fill_holes(grid >= 0)
    pad = np.pad(solid, 1)
    cells = np.argwhere(grid >= 0) + 1
    out = np.zeros((int(grid.max()) + 1, 6), bool)
    idx = grid[tuple((cells - 1).T)]
    for f, (axis, sign) in enumerate([(a, s) for a in range(3) for s in (-1, 1)]):
        nb = cells.copy()
        nb[:, axis] += sign
        out[idx, f] = ~pad[tuple(nb.T)]
    return out


def normal_class(faces: np.ndarray) -> np.ndarray:
    """str[N]: bottom if the -z face is exposed, else top if +z, else side, else edge."""
    side = faces[:, :4].any(1)
    return np.where(
        faces[:, 4], "bottom", np.where(faces[:, 5], "top", np.where(side, "side", "edge"))
    )


def lattice_stats(env, assets: list[int], n_poses: int, seed: int) -> dict[int, np.ndarray]:
    """Per asset, float[N, 4]: (share of sampled reachable poses that see the voxel, highest
    seeing pose z, farthest seeing pose's horizontal distance, lowest seeing pose z); NaN where
    no sampled pose sees it."""
    bank = env.bank
    grids = np.asarray(bank.asset_grid)
    origins = np.asarray(bank.asset_origin, np.float64)
    pitches = np.asarray(bank.asset_pitch, np.float64)
    cfg = vis.VisibilityConfig.make(
        env.scanner_cfg,
        env.config.drone,
        min_height=env.config.drone.half_height,
        world_pitch=float(bank.info.pitch),
    )
    prober = vis.Prober(grids, origins, pitches, cfg)
    rng = np.random.default_rng(seed)
    out = {}
    for a in assets:
        cen = prober.centres(a)
        poses = vis.pose_lattice(grids[a], origins[a], float(pitches[a]), cfg)
        poses = poses[rng.permutation(len(poses))[:n_poses]]
        pi, vi = np.nonzero(vis.in_reach(cen[None] - poses[:, None], cfg))
        seen, _ = prober.seen(a, poses[pi], cen[vi])
        st = np.full((len(cen), 4), np.nan)
        st[:, 0] = np.bincount(vi[seen], minlength=len(cen)) / len(poses)
        for v in range(len(cen)):
            p = poses[pi[seen & (vi == v)]]
            if len(p):
                dh = np.hypot(*(p[:, :2] - cen[v, :2]).T)
                st[v, 1:] = p[:, 2].max(), dh.max(), p[:, 2].min()
        out[a] = st
    return out


def obstacle_distance(env, layout: int, points: np.ndarray, slot: int) -> np.ndarray:
    """float[N]: metres from each world point to the nearest obstacle cell or other object's
    cell of the layout (inf if none)."""
    occ = np.asarray(env.bank.occ[layout])
    pitch = float(env.bank.info.pitch)
    cls = np.asarray(env.bank.obj_class[layout])
    own = np.zeros(occ.shape, bool)
    # Cells of the object itself: those within a pitch of its own voxels are not obstacles.
    vox = np.asarray(env.bank.vox_pos[layout, slot])[np.asarray(env.bank.vox_valid[layout, slot])]
    ijk = np.clip((vox / pitch).astype(int), 0, np.array(occ.shape) - 1)
    own[tuple(ijk.T)] = True
    own = ndimage.binary_dilation(own, iterations=2)
    other = (occ >= OBSTACLE) & ~own
    del cls
    if not other.any():
        return np.full(len(points), np.inf)
    dist = ndimage.distance_transform_edt(~other) * pitch
    ijk = np.clip((points / pitch).astype(int), 0, np.array(occ.shape) - 1)
    return dist[tuple(ijk.T)]


def summarize(values: np.ndarray) -> dict:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return {"n": 0}
    q = np.percentile(v, [10, 50, 90])
    return {
        "n": int(len(v)),
        "mean": round(float(v.mean()), 4),
        "p10": round(float(q[0]), 4),
        "median": round(float(q[1]), 4),
        "p90": round(float(q[2]), 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="island-small")
    ap.add_argument("--policy", default="scripted", choices=("scripted", "random"))
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--num-layouts", type=int, default=16)
    ap.add_argument("--decisions", type=int, default=3000)
    ap.add_argument("--voxel-set", default="unity", choices=("unity", "shell"))
    ap.add_argument(
        "--touched",
        type=float,
        default=0.5,
        help="an object counts as worked on at this scanned fraction",
    )
    ap.add_argument("--poses", type=int, default=1500, help="lattice poses sampled per asset")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    t0 = time.time()
    env = ov.make(
        "random",
        scene=args.scene,
        num_layouts=args.num_layouts,
        max_steps=args.decisions,
        compute_fan=False,
        voxel_set=args.voxel_set,
    )
    t_env = time.time() - t0
    core, done, first = rollout(env, args.envs, args.decisions, args.policy, args.seed)
    t_roll = time.time() - t0 - t_env

    bank = env.bank
    unreach = np.asarray(env.unreachable)[core.layout]  # [E, K, V] pre-scanned (not counted)
    valid = np.asarray(bank.vox_valid)[core.layout]
    count = valid & ~unreach  # counted voxels
    present = np.asarray(bank.obj_class)[core.layout] >= 0
    obj_asset = np.asarray(bank.obj_asset)[core.layout]
    n_cnt = count.sum(-1)
    n_done = (count & core.scanned).sum(-1)
    frac = np.where(n_cnt > 0, n_done / np.maximum(n_cnt, 1), 0.0)
    worked = present & (frac >= args.touched)
    grids = np.asarray(bank.asset_grid)
    faces = {a: exposed_faces(grids[a]) for a in np.unique(obj_asset[present])}
    local_z = {
        a: vis._centres(
            grids[a], np.asarray(bank.asset_origin[a], np.float64), float(bank.asset_pitch[a])
        )[:, 2]
        for a in faces
    }
    lat = lattice_stats(env, [int(a) for a in faces], args.poses, args.seed)

    rows = {"all": [], "left": []}  # per voxel: (class, z, share, zmax, dhmax, zmin, d_obst)
    timing = []
    thresholds = {}
    for e, k in zip(*np.nonzero(present & (n_cnt > 0)), strict=True):
        a = int(obj_asset[e, k])
        cnt = count[e, k]
        t = first[e, k][cnt]
        t_sorted = np.sort(np.where(t < 0, np.iinfo(np.int32).max, t))
        for p in (0.5, 0.7, 0.9, 1.0):
            need = int(np.ceil(p * cnt.sum()))
            thresholds.setdefault(p, []).append(bool(t_sorted[need - 1] < np.iinfo(np.int32).max))
        if not worked[e, k]:
            continue
        v_idx = np.flatnonzero(cnt)
        world = np.asarray(bank.vox_pos[int(core.layout[e]), k])[v_idx]
        d_obs = obstacle_distance(env, int(core.layout[e]), world, int(k))
        cls = normal_class(faces[a][v_idx])
        for j, v in enumerate(v_idx):
            row = (cls[j], local_z[a][v], *lat[a][v], d_obs[j])
            rows["all"].append(row)
            if not core.scanned[e, k, v]:
                rows["left"].append(row)
        if t_sorted[-1] < np.iinfo(np.int32).max:  # completed
            n = len(t_sorted)
            t_first = t_sorted[0]
            t90 = t_sorted[int(np.ceil(0.9 * n)) - 1]
            timing.append((t90 - t_first, t_sorted[-1] - t90))

    def table(rs):
        if not rs:
            return {"n": 0}
        cls = np.array([r[0] for r in rs])
        num = np.array([r[1:] for r in rs], float)
        share = num[:, 1]
        return {
            "n": len(rs),
            "normal": {
                c: round(float(np.mean(cls == c)), 4) for c in ("bottom", "top", "side", "edge")
            },
            "height_m": summarize(num[:, 0]),
            "height_below_0.5m": round(float(np.mean(num[:, 0] < 0.5)), 4),
            "pose_share": summarize(np.nan_to_num(share, nan=0.0)),
            "pose_share_below_1pct": round(float(np.mean(np.nan_to_num(share) < 0.01)), 4),
            "unseen_in_pose_sample": round(float(np.mean(np.isnan(num[:, 2]))), 4),
            "highest_seeing_pose_z_m": summarize(num[:, 2]),
            "farthest_seeing_pose_m": summarize(num[:, 3]),
            "obstacle_distance_m": summarize(num[:, 5]),
            "obstacle_within_1.5m": round(float(np.mean(num[:, 5] < 1.5)), 4),
        }

    names = load_scene(args.scene).objects.assets
    per_asset = {}
    for a in np.unique(obj_asset[present]):
        sel = present & (obj_asset == a)
        left = count & ~core.scanned
        per_asset[names[int(a)]] = {
            "present": int(sel.sum()),
            "counted_voxels": int(n_cnt[sel][0]),
            "completed": int((frac[sel] >= 1.0).sum()),
            "at_90pct": int((frac[sel] >= 0.9).sum()),
            "mean_fraction": round(float(frac[sel].mean()), 4),
            "left_voxels_worked_on": int(left[sel & worked].sum()),
        }
    tim = np.array(timing, float).reshape(-1, 2)
    result = {
        "scene": args.scene,
        "policy": args.policy,
        "envs": args.envs,
        "num_layouts": args.num_layouts,
        "decisions": args.decisions,
        "voxel_set": args.voxel_set,
        "touched": args.touched,
        "poses": args.poses,
        "objects_present": int(present.sum()),
        "objects_completed_env": int((np.asarray(core.done_objects) & present).sum()),
        "completed_at_threshold": {str(p): int(np.sum(v)) for p, v in thresholds.items()},
        "objects_worked_on": int(worked.sum()),
        "envs_ended_before_limit": int(
            np.sum((np.asarray(done) > 0) & (np.asarray(core.steps) < args.decisions))
        ),
        "counted_voxels_per_object": summarize(n_cnt[present]),
        "scanned_fraction_worked_on": summarize(frac[worked]),
        "per_asset": per_asset,
        "voxels_all_worked_on": table(rows["all"]),
        "voxels_left_worked_on": table(rows["left"]),
        "completed_objects_decisions": {
            "n": len(tim),
            "first_to_90pct": summarize(tim[:, 0]) if len(tim) else {"n": 0},
            "90_to_100pct": summarize(tim[:, 1]) if len(tim) else {"n": 0},
            "last10_share_of_time": summarize(tim[:, 1] / np.maximum(tim.sum(1), 1))
            if len(tim)
            else {"n": 0},
        },
        "seconds": {
            "env": round(t_env, 1),
            "rollout": round(t_roll, 1),
            "total": round(time.time() - t0, 1),
        },
    }
    print(json.dumps(result, indent=1))
    out = (
        Path(args.out)
        if args.out
        else Path(__file__).parent
        / "results"
        / (f"completion-{args.scene}-{args.policy}-{args.voxel_set}.json")
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
