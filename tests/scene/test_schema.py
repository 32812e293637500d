"""The field table (lrfcal.scene.fields) against its sources: SI prefixes, DESIGN.md, README.

Expected values come from definitions, not from the code: a unit factor is the ratio of
the SI prefixes named by the file key's and the SI key's suffixes (mm = 1e-3 m, ...);
the mission names and their fields are DESIGN.md's ("Priors"); the documented keys are
those of README.md's scene reference block.
"""

from __future__ import annotations

import ast
import io
import math
import re
import tokenize
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from lrfcal.errors import SceneError
from lrfcal.inference.priors import SUPPORT
from lrfcal.scene import fields as schema
from lrfcal.scene.scene import resolve_field, validate_override, with_params

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "src" / "lrfcal"

#: Unit suffix -> value in SI (definitions of the SI prefixes; ° C is an offset scale,
#: kept at 1 because the table passes temperatures through unchanged).
UNIT = {
    "m": 1.0, "mm": 1e-3, "km": 1e3, "nm": 1e-9, "rad": 1.0, "mrad": 1e-3, "s": 1.0,
    "ns": 1e-9, "J": 1.0, "W": 1.0, "A": 1.0, "nA": 1e-9, "Hz": 1.0, "MHz": 1e6,
    "per_m": 1.0, "per_km": 1e-3, "Pa": 1.0, "kPa": 1e3, "C": 1.0, "ppm": 1.0,
    "deg": None, "A_W": 1.0, "W_m2_nm": 1.0, "photons": 1.0,
}  # fmt: skip


def _suffix(name: str) -> str | None:
    for u in sorted(UNIT, key=len, reverse=True):
        if name.endswith("_" + u):
            return u
    return None


def test_every_factor_is_the_ratio_of_the_named_units():
    for f in schema.SCHEMA:
        if f.kind != "number" or f.factor is None:  # incidence_deg, visibility_km
            continue
        file_unit = _suffix(f.key)
        si_unit = _suffix(f.si_key) if f.si_key else None
        if f.file_key == "atmosphere.pressure_kPa":
            si_unit = "Pa"  # passed to air_refractive_index(pressure_pa=...)
        if file_unit is None:  # dimensionless: efficiency, reflectance, C, ...
            assert f.factor == 1.0, f.file_key
            continue
        expected = UNIT[file_unit] / (UNIT[si_unit] if si_unit else UNIT[file_unit])
        if si_unit is None and f.file_key.startswith("transmitter."):
            expected = UNIT[file_unit]  # static config numbers, SI by their suffix
        assert f.factor == pytest.approx(expected, rel=1e-15), f.file_key


def test_every_file_number_has_its_unit_in_its_name_or_is_dimensionless():
    dimensionless = re.compile(
        r"(efficiency|reflectance|cos_incidence|solid_fraction|exponent|threshold_factor"
        r"|scintillation_index|refractive_index|relative_humidity|excess_noise_factor"
        r"|operational_coefficient|magnification)$"
    )
    for f in schema.SCHEMA:
        if f.kind == "number" and f.in_file:
            assert _suffix(f.key) or dimensionless.search(f.key), f.file_key


@pytest.mark.parametrize("f", [f for f in schema.SCHEMA if f.factor is not None], ids=str)
def test_to_si_and_to_file_are_inverse(f):
    v = 0.37
    assert schema.to_file(f.file_key, schema.to_si(f.file_key, v)) == pytest.approx(v, 1e-15)


def test_incidence_degrees_to_cosine_both_ways():
    for deg in (0.0, 30.0, 60.0, 89.0):
        cos = schema.to_si("target.incidence_deg", deg, math)
        assert cos == pytest.approx(math.cos(deg * math.pi / 180), rel=1e-13)
        assert float(schema.to_si("target.incidence_deg", deg)) == pytest.approx(cos, 1e-15)
        back = schema.to_file("target.incidence_deg", np.float64(cos), np)
        assert back == pytest.approx(deg, abs=1e-12)


def test_mission_names_are_designs():
    # DESIGN.md, Priors: C -> calibration.operational_coefficient, rho -> target.reflectance,
    # alpha_per_km -> atmosphere.extinction_per_km, cos_phi -> the incidence cosine.
    assert schema.PARAM_ALIASES == {
        "C": "calibration.operational_coefficient",
        "rho": "target.reflectance",
        "alpha_per_km": "atmosphere.extinction_per_km",
        "cos_phi": "target.cos_incidence",
    }
    for name, key in schema.PARAM_ALIASES.items():
        assert resolve_field(name) == key


def test_prior_support_is_the_field_bounds():
    for name in schema.PARAM_ALIASES:
        assert schema.support(name) == SUPPORT[name]


@pytest.mark.parametrize(
    "f", [f for f in schema.SCHEMA if f.overridable and f.bounds is not None], ids=str
)
def test_overrides_use_the_loader_bounds(f):
    b = f.bounds
    inside = [x for x in (b.lo, b.hi, 0.5, 1.5, 1e3) if math.isfinite(x) and x in b]
    ends = [(b.lo, b.lo_open), (b.hi, b.hi_open)]
    assert inside, f.file_key
    for x in inside:
        if f.limit is None or x <= f.limit[0]:
            validate_override(None, f.file_key, x, "obs.csv: row 2")
    for end, is_open in ends:
        if not math.isfinite(end):
            continue
        outside = end if is_open else end - 1e-9 if end == b.lo else end + 1e-9
        with pytest.raises(SceneError, match=re.escape(f.file_key)):
            validate_override(None, f.file_key, outside, "obs.csv: row 2")


def test_with_params_conversion_adds_no_op_for_a_unit_factor_of_one():
    import jax

    from lrfcal.scene.scene import Scene, SceneConfig

    scene = Scene({"reflectance": jnp.asarray(0.3), "C": jnp.asarray(1.0)}, SceneConfig())
    jaxpr = jax.make_jaxpr(lambda r: with_params(scene, rho=r).params["reflectance"])(0.2)
    assert not jaxpr.jaxpr.eqns  # identity: nothing traced


# --------------------------------------------------------------------------------------
# The scene reference's full example (docs/scenes.md).
# --------------------------------------------------------------------------------------
#: In the schema, not yet in the documented example (empty: every key is there).
README_PENDING: set[str] = set()
_ASSIGN = re.compile(r"(?:^|#\s*|,\s*|\+\s*|\bor\s+)([a-z][A-Za-z0-9_]*)\s*=(?!=)")


def _readme_block() -> str:
    text = (ROOT / "docs" / "scenes.md").read_text(encoding="utf-8")
    sec = text[text.index("## A full example") :]
    block = sec[sec.index("```toml") + len("```toml") :]
    return block[: block.index("```")]


def _readme_sections() -> dict[str, str]:
    out, section = {"": ""}, ""
    for line in _readme_block().splitlines():
        m = re.match(r"\s*\[([\w.]+)\]", line)
        if m:
            section = m.group(1)
            out.setdefault(section, "")
            line = line[m.end() :]
        out[section] += line + "\n"
    return out


def test_readme_documents_only_schema_keys():
    for section, text in _readme_sections().items():
        assert section in schema.SECTIONS, section
        for line in text.splitlines():
            for key in _ASSIGN.findall(line.strip()):
                assert key in schema.section_keys(section), f"README [{section}] {key}"


def test_readme_documents_every_schema_key():
    sections = _readme_sections()
    missing = set()
    for f in schema.SCHEMA:
        if not f.in_file or f.kind == "table" and f.section == "":
            continue
        if f.kind == "table":  # a nested table: its header
            documented = f.file_key in sections
        else:
            documented = re.search(rf"\b{re.escape(f.key)}\b", sections.get(f.section, ""))
        if not documented:
            missing.add(f.file_key)
    assert missing == README_PENDING


# --------------------------------------------------------------------------------------
# The rules on the files the schema serves: unit factors only in the field table.
# --------------------------------------------------------------------------------------
MODULES = [
    "scene/scene.py", "scene/check.py", "scene/parse.py", "scene/fields.py",
    "inference/observations.py", "physics/units.py",
]  # fmt: skip


@pytest.mark.parametrize("name", MODULES)
def test_no_unit_factor_literal_outside_the_schema(name):
    if name == "scene/fields.py":
        return
    src = (SRC / name).read_text(encoding="utf-8")
    numbers = {
        float(t.string)
        for t in tokenize.generate_tokens(io.StringIO(src).readline)
        if t.type == tokenize.NUMBER and not t.string.endswith("j")
    }
    assert not numbers & {1e-3, 1e-6, 1e-9, 1e3, 1e6, 1e9}, name


@pytest.mark.parametrize("name", MODULES)
def test_functions_are_small(name):
    src = (SRC / name).read_text(encoding="utf-8")
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.FunctionDef):
            assert node.end_lineno - node.lineno + 1 <= 80, f"{name}: {node.name}"
