"""Shared fixtures: hand-made and real banks with their ray-acceleration data (per session)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from octovox_jax.sensors.raycast import build_ray_accel
from octovox_jax.sensors.testing import make_synthetic_bank


@pytest.fixture(scope="session")
def synth():
    """(numpy bank, device bank, accel) of a 32 x 32 x 16 m scene: walls, 8 stones, 3 objects."""
    bank = make_synthetic_bank(
        grid_shape=(32, 32, 16),
        num_layouts=3,
        num_stones=8,
        num_objects=3,
        sensor_radius=8.0,
        seed=3,
    )
    return bank, jax.tree.map(jnp.asarray, bank), build_ray_accel(bank)


@pytest.fixture(scope="session")
def island_small():
    """(numpy bank, device bank, accel) of the real island-small scene (2 layouts)."""
    from octovox_jax.scenes import build_bank

    bank = jax.tree.map(jnp.asarray, build_bank("island-small", 2, seed=1))
    host = jax.tree.map(lambda x: jax.device_get(x), bank)
    return host, bank, build_ray_accel(host)


@pytest.fixture(scope="session")
def island_large():
    """(numpy bank, device bank, accel) of the real island-large scene (2 layouts)."""
    from octovox_jax.scenes import build_bank

    bank = jax.tree.map(jnp.asarray, build_bank("island-large", 2, seed=2))
    host = jax.tree.map(lambda x: jax.device_get(x), bank)
    return host, bank, build_ray_accel(host)
