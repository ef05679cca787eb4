"""The ray accelerator's packed voxel tables (host NumPy, no compile): component-major centres and
normals and the per-voxel asset pitch read exactly what the padded [K, V] slots hold."""

import numpy as np

from octovox_jax.sensors.raycast import build_ray_accel, unpacked
from octovox_jax.sensors.testing import make_synthetic_bank


def test_packed_tables_match_the_slots():
    bank = make_synthetic_bank(num_layouts=3, num_objects=3, max_objects=5, seed=2)
    accel = build_ray_accel(bank)
    valid = np.asarray(bank.vox_valid)
    n_lay, _, n_vox = valid.shape
    index = np.asarray(accel.pack_index)
    pos, nrm = np.asarray(accel.pack_pos), np.asarray(accel.pack_normal)
    pitch = np.asarray(accel.pack_pitch)
    n = index.shape[1]
    assert pos.shape == nrm.shape == (n_lay, 3, n) and pitch.shape == (n_lay, n)
    vox_pos = np.asarray(bank.vox_pos).reshape(n_lay, -1, 3)
    asset, asset_pitch = np.asarray(bank.obj_asset), np.asarray(bank.asset_pitch)
    for lay in range(n_lay):
        real = index[lay] >= 0
        idx = index[lay, real]
        np.testing.assert_array_equal(idx, np.flatnonzero(valid[lay].reshape(-1)))
        np.testing.assert_array_equal(pos[lay][:, real], vox_pos[lay, idx].T)
        np.testing.assert_array_equal(pitch[lay, real], asset_pitch[asset[lay, idx // n_vox]])
        # Padding reads as zero everywhere (no voxel, no normal, no pitch).
        assert not pos[lay][:, ~real].any() and not nrm[lay][:, ~real].any()
        assert not pitch[lay, ~real].any()
        # Real normals are unit vectors or zero (no outward direction).
        length = np.linalg.norm(nrm[lay][:, real], axis=0)
        assert np.all((np.abs(length - 1) < 1e-5) | (length == 0))


def test_unpacked_drops_every_table():
    accel = unpacked(build_ray_accel(make_synthetic_bank(num_layouts=2, seed=1)))
    for table in (accel.pack_index, accel.pack_pos, accel.pack_normal, accel.pack_pitch):
        assert table.shape[0] == 2 and table.shape[-1] == 0
