"""Effects as components: each effect variant is a small equinox
Module built from the scene's params and config; an absent effect is None.

The expected values are definitions (which component a config names, which leaves it
holds) or identities of the geometry (a tilted circle is the ellipse of semi-axes r and
r·cos φ); the physics itself is checked against mpmath elsewhere (test_link.py,
test_rmax.py), unchanged by this split.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import kind_spec

import lrfcal
from lrfcal.physics.atmosphere import Atmosphere
from lrfcal.physics.beam import FlatTopBeam, GaussianBeam
from lrfcal.physics.fading import GammaFading, LognormalFading
from lrfcal.physics.link import log_gain
from lrfcal.physics.target import CircleTarget, EllipseTarget, ExtendedTarget, RectangleTarget

TARGETS = {
    "extended": ExtendedTarget,
    "circle": CircleTarget,
    "tilted_circle": EllipseTarget,
    "ellipse": EllipseTarget,
    "rectangle": RectangleTarget,
}


@pytest.mark.parametrize("kind", TARGETS)
@pytest.mark.parametrize("beam", ["gaussian", "flat_top"])
def test_components_follow_the_config(kind, beam):
    s = kind_spec(kind, beam).scene()
    assert type(s.target) is TARGETS[kind]
    assert type(s.beam) is (GaussianBeam if beam == "gaussian" else FlatTopBeam)
    assert isinstance(s.atmosphere, Atmosphere)
    assert s.atmosphere.extinction_per_m is s.params["extinction_per_m"]
    assert s.specular is None and s.refraction is None and s.fading is None
    # the components are views of params: the Scene's leaves are the params' leaves
    assert len(jax.tree_util.tree_leaves(s)) == len(s.params)


def test_absent_options_are_none_fields():
    plain = kind_spec("circle").scene()
    assert plain.beam.waist_m is None and plain.beam.jitter_rad is None
    rich = kind_spec("circle", waist_mm=2.0, jitter_mrad=0.1, alpha_per_km=None).scene()
    assert rich.beam.waist_m == rich.params["waist_m"]
    assert rich.beam.jitter_rad == rich.params["jitter_rad"]
    assert rich.atmosphere is None
    ln = kind_spec("circle", fading="lognormal", fading_param=0.2).scene()
    gm = kind_spec("circle", fading="gamma", fading_param=3).scene()
    assert isinstance(ln.fading, LognormalFading) and isinstance(gm.fading, GammaFading)
    assert gm.fading.modes == 3


def test_tilted_circle_is_the_ellipse_of_its_projection():
    """A circle of radius r tilted by φ projects to the ellipse (r, r cos φ)."""
    tilted = kind_spec("tilted_circle").scene()
    r, c = tilted.params["radius_m"], tilted.params["cos_phi"]
    t = tilted.target
    assert float(t.a) == float(r) and float(t.b) == float(r * c)
    ellipse = kind_spec("ellipse", cos_phi=float(c)).replace(size=(float(r), float(r))).scene()
    ranges = np.geomspace(10.0, 1e5, 9)
    np.testing.assert_array_equal(log_gain(tilted, ranges), log_gain(ellipse, ranges))


def test_with_params_broadcasts_through_the_components_and_keeps_the_structure():
    s = kind_spec("rectangle").scene()
    heights = jnp.array([0.5, 1.0, 2.0])
    batch = lrfcal.with_params(s, **{"target.height_m": heights})
    assert batch.target.b.shape == (3,)
    assert jax.tree_util.tree_structure(batch) == jax.tree_util.tree_structure(
        lrfcal.with_params(s, **{"target.height_m": jnp.array([3.0, 4.0, 5.0])})
    )
    g = log_gain(batch, 1000.0)
    one = [
        float(log_gain(lrfcal.with_params(s, **{"target.height_m": h}), 1000.0)) for h in heights
    ]
    np.testing.assert_allclose(g, one, rtol=1e-15)


def test_jit_caches_by_structure():
    """Two scenes with the same structure and other numbers share one compiled program."""
    s = kind_spec("ellipse").scene()
    f = jax.jit(lambda sc: lrfcal.max_range(sc).range_m)
    f(s)
    f(lrfcal.with_params(s, rho=0.5, C=0.7))
    assert f._cache_size() == 1
