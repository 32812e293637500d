"""Effective reflectance ρ_eff = ρ cos φ (V(9)), plus a Phong highlight
ρ_sh cos^γ(2φ) with the cosine clamped at 0 (V(22)-(23)).

For a composite target cos φ is the mean cosine 2/π (V, "Target Shape"); the scene
loader puts that number in ``cos_phi``.
"""

from __future__ import annotations

import jax.numpy as jnp


def log_effective_reflectance(scene):
    """log ρ_eff; -inf when ρ cos φ = 0 and there is no highlight."""
    p = scene.params
    cos_phi = p["cos_phi"]
    diffuse = p["reflectance"] * cos_phi
    if not scene.config.specular:
        return jnp.log(diffuse)
    c2 = 2.0 * jnp.square(cos_phi) - 1.0  # cos 2φ
    pos = c2 > 0
    safe = jnp.where(pos, c2, 1.0)
    highlight = jnp.where(
        pos, p["specular_reflectance"] * jnp.exp(p["specular_exponent"] * jnp.log(safe)), 0.0
    )
    return jnp.log(diffuse + highlight)
