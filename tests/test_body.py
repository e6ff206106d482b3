"""system.body: the mass and inertia of a disk, or of a sphere moving in the plane."""

import math

import numpy as np
import pytest

from activegran import config, units
from activegran.preparation import initial_state


@pytest.mark.parametrize("body, mass, inertia", [
    ("disk", lambda d: np.pi * d**2 / 4, lambda m, d: m * d**2 / 8),
    ("sphere", lambda d: np.pi * d**3 / 6, lambda m, d: m * d**2 / 10),
])
def test_initial_grains_have_the_mass_and_inertia_of_their_body(body, mass, inertia):
    cfg = config.load(overrides={"system.particles": 50, "system.body": body,
                                 "system.density": 2.0})
    st = initial_state(cfg)
    d = st["diameter"]
    np.testing.assert_allclose(st["mass"], 2.0 * mass(d), rtol=1e-14)
    np.testing.assert_allclose(st["inertia"], inertia(st["mass"], d), rtol=1e-14)


def test_time_step_follows_the_lightest_pair_of_the_body():
    disk = config.load(overrides={"system.body": "disk"})
    sphere = config.load(overrides={"system.body": "sphere"})
    ratio = units.derive(sphere).time_step / units.derive(disk).time_step
    # m_sphere / m_disk = (2/3) d_min for the lightest grain
    assert ratio == pytest.approx(math.sqrt(2 / 3 * disk.system.diameter_min), rel=1e-12)


def test_an_unknown_body_is_refused_in_one_line():
    with pytest.raises(config.ConfigError, match="system.body must be one of disk, sphere"):
        config.load(overrides={"system.body": "cube"})


def test_disks_and_spheres_are_not_batched_together():
    """One batch shares one time step (that of system 0): a sphere behind a disk would run at
    t_c/18 of its own lightest pair. check_batch refuses the mix; a sweep groups them apart."""
    from activegran.sweep.groups import _shared

    disk = config.load(overrides={"system.body": "disk"})
    sphere = config.load(overrides={"system.body": "sphere"})
    with pytest.raises(ValueError, match="system.body"):
        config.check_batch([disk, sphere])
    assert _shared(disk) != _shared(sphere)
