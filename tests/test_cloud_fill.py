"""The fill made the way a YADE script makes one (pyclog.validation.cloud_fill), used by the study of
the fill protocol: a real non-overlapping packing of the fill column, its velocities as stated.

Geometry is exact (no tolerance beyond float64 rounding of the comparisons); the velocity statistics
are tested at about 5 standard errors, so a wrong distribution fails and the right one passes for
any seed with probability ~1 - 1e-6.
"""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pyclog.errors import ParameterError
from pyclog.hopper.fill import random_fill
from pyclog.hopper.geometry import fill_region
from pyclog.validation import cloud_fill
from pyclog.validation.common import HOPPER_TAIL


@pytest.fixture(scope="module")
def cfg():
    return HOPPER_TAIL.pyclog_config()


def test_cloud_is_a_packing_of_the_column(cfg):
    n, d = cfg["grains"]["count"], cfg.d
    z0, z1, rho = fill_region(cfg)
    pos = cloud_fill.cloud_positions(cfg, 7)
    assert pos.shape == (n, 3)
    assert len(cKDTree(pos).query_pairs(d * (1 - 1e-12))) == 0  # no two grains overlap
    assert np.hypot(pos[:, 0], pos[:, 1]).max() <= rho
    assert pos[:, 2].min() >= z0 and pos[:, 2].max() <= z0 + cloud_fill.MARGIN * (z1 - z0)
    assert pos[:, 2].max() + d <= cloud_fill.cloud_top(cfg)
    # the box's walls and corners hold more than their share: the column of N grains is taller than
    # pyclog's (about 1.16 x), but not as tall as the box
    assert 1.05 * (z1 - z0) < pos[:, 2].max() - z0 < cloud_fill.MARGIN * (z1 - z0)


def test_cloud_is_deterministic_per_seed(cfg):
    a, b, c = (cloud_fill.cloud_positions(cfg, s) for s in (3, 3, 4))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_uniform_components(cfg):
    v = cfg["protocol"]["fill_speed"]
    vel = np.concatenate([cloud_fill.uniform_components(cfg, s) for s in range(1, 11)])  # 13,500 components
    assert np.abs(vel).max() <= v
    # mean square of a component: v^2 / 3, standard deviation of one square v^2 * 2 / sqrt(45)
    se = v * v * 2 / math.sqrt(45) / math.sqrt(vel.size)
    assert abs((vel**2).mean() - v * v / 3) < 5 * se
    assert abs(vel.mean()) < 5 * v / math.sqrt(3 * vel.size)
    # against pyclog's isotropic fill (speeds uniform in [0, v]): 3 times the kinetic energy on average
    ke_pyclog = np.mean([(random_fill(cfg, s)[2] ** 2).sum(1).mean() for s in range(1, 11)])
    assert 2.5 < (vel**2).sum(1).mean() / ke_pyclog < 3.5


def test_parts_switch_alone(cfg):
    pos, diam, vel = random_fill(cfg, 5)
    p, d, v = cloud_fill.fill(cfg, 5, placement="pyclog", velocities="pyclog")
    assert np.array_equal(p, pos) and np.array_equal(v, vel) and np.array_equal(d, diam)
    p, _, v = cloud_fill.fill(cfg, 5, placement="pyclog", velocities="components")
    assert np.array_equal(p, pos) and not np.allclose(v, vel)
    p, _, v = cloud_fill.fill(cfg, 5, placement="cloud", velocities="pyclog")
    assert np.array_equal(v, vel) and np.array_equal(p, cloud_fill.cloud_positions(cfg, 5))


def test_refusals(cfg):
    with pytest.raises(ParameterError, match="grains.size_spread"):
        cloud_fill.cloud_positions(cfg.with_changes({"grains.size_spread": 0.2}), 1)
    with pytest.raises(ValueError, match="placement"):
        cloud_fill.fill(cfg, 1, placement="box")


def test_the_cloud_ends_at_the_first_sphere_without_room(cfg, monkeypatch):
    """makeCloud's rule: with one try a sphere the cloud ends early, and too few grains in the column
    is refused, naming grains.count."""
    monkeypatch.setattr(cloud_fill, "TRIES_PER_SPHERE", 1)
    with pytest.raises(ParameterError, match="grains.count"):
        cloud_fill.cloud_positions(cfg, 1)
