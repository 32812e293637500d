"""Priors: a ``[priors]`` table (in the scene file or a separate TOML), DESIGN.md names.

Families and argument names: ``uniform(low, high)``, ``beta(a, b)``,
``normal(loc, scale)``, ``truncnormal(loc, scale, low, high)``,
``lognormal(loc, scale)`` (of the log), ``halfnormal(scale)``. Options:

* ``per = "<column>"``: one parameter per group of that observation column;
* ``pool = "partial"`` (with ``per``): the groups share a population. The prior's
  location (``loc``; for uniform/beta the logit of its centre) gets a population
  spread ``tau ~ HalfNormal(pool_scale)`` (default 0.5, on the log/logit scale), so a
  new group can be forecast from the population.

A parameter without a prior stays fixed at its scene value. With no ``[priors]`` at all,
:func:`default_priors` applies (documented in the README).

In Python, :func:`as_priors` also takes the tables as a dict, with a numpyro
distribution in place of ``dist`` and its arguments (``dist.LogNormal(-2.3, 1.0)``, or
``{"dist": dist.LogNormal(-2.3, 1.0), "per": "condition"}``). It becomes the same
:class:`Prior` the table would, with the same checks: ``Uniform``, ``Beta``, ``Normal``
(truncated to the parameter's support, as ``normal`` is), ``TruncatedNormal`` with both
``low`` and ``high``, ``LogNormal`` and ``HalfNormal``, with scalar arguments.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from numpyro.distributions.truncated import TwoSidedTruncatedDistribution

from lrfcal.errors import PriorError
from lrfcal.scene import fields as schema
from lrfcal.scene.parameters import PARAMETERS

__all__ = ["Prior", "parse_priors", "load_priors", "as_priors", "default_priors", "check_scene"]

FAMILIES = {
    "uniform": ("low", "high"),
    "beta": ("a", "b"),
    "normal": ("loc", "scale"),
    "truncnormal": ("loc", "scale", "low", "high"),
    "lognormal": ("loc", "scale"),
    "halfnormal": ("scale",),
}
#: (low, high) of each parameter: a physical one has the bounds of the scene field it
#: names (lrfcal.scene.fields); sigma_obs is not a scene field.
SUPPORT = {n: schema.support(n) for n in ("C", "rho", "alpha_per_km", "cos_phi")} | {
    "sigma_obs": (0.0, math.inf)
}


@dataclasses.dataclass(frozen=True)
class Prior:
    name: str
    family: str
    args: tuple[tuple[str, float], ...]
    per: str | None = None
    pool: str | None = None  # None | "partial"
    pool_scale: float = 0.5
    source: str = dataclasses.field(default="", compare=False)  # the file it came from

    @property
    def kw(self) -> dict[str, float]:
        return dict(self.args)

    def kw_for(self, labels=None) -> dict:
        """Arguments, with per-group tables expanded in ``labels`` order."""
        out = {}
        for k, v in self.args:
            if isinstance(v, tuple):
                table = dict(v)
                if labels is None:
                    raise PriorError(f"priors.{self.name}.{k}: a per-group table needs per")
                missing = [lab for lab in labels if lab not in table]
                if missing:
                    lab = missing[0]
                    row = labels.where(lab) if hasattr(labels, "where") else ""
                    src = f" in {self.source}" if self.source else ""
                    at = f" (first in data {row})" if row else ""
                    raise PriorError(
                        f"priors.{self.name}.{k}{src}: no value for group {lab!r}{at}; "
                        f"the table has {', '.join(table)}"
                    )
                out[k] = jnp.asarray([table[lab] for lab in labels])
            else:
                out[k] = v
        return out

    def distribution(self, labels=None) -> dist.Distribution:
        kw = self.kw_for(labels)
        if self.family == "normal":  # truncated to the parameter's support
            lo, hi = SUPPORT[self.name]
            return dist.TruncatedNormal(
                kw["loc"], kw["scale"], low=lo, high=None if math.isinf(hi) else hi
            )
        return make_distribution(self.family, kw)

    @property
    def support(self) -> tuple[float, float]:
        """(low, high) of the prior's support (a per-group bound table: its widest)."""
        kw = {
            k: (min(x for _, x in v) if k == "low" else max(x for _, x in v))
            if isinstance(v, tuple)
            else v
            for k, v in self.args
        }
        lo, hi = SUPPORT[self.name]
        if "low" in kw:
            return kw["low"], kw["high"]
        if self.family == "beta":
            return 0.0, 1.0
        return lo, hi

    def describe(self) -> str:
        args = ", ".join(f"{k}={_fmt(v)}" for k, v in self.args)
        s = f"{self.name} ~ {self.family}({args})"
        if self.per:
            s += f" per {self.per}" + (" (partial pooling)" if self.pool else "")
        return s

    def to_toml(self) -> str:
        parts = [f'dist = "{self.family}"'] + [f"{k} = {_toml(v)}" for k, v in self.args]
        if self.per:
            parts.append(f'per = "{self.per}"')
        if self.pool:
            parts += [f'pool = "{self.pool}"', f"pool_scale = {self.pool_scale!r}"]
        return f"{self.name} = {{ {', '.join(parts)} }}"


def _fmt(v) -> str:
    return "{" + ", ".join(f"{a}: {b:g}" for a, b in v) + "}" if isinstance(v, tuple) else f"{v:g}"


def _toml(v) -> str:
    return (
        "{ " + ", ".join(f'"{a}" = {b!r}' for a, b in v) + " }" if isinstance(v, tuple) else repr(v)
    )


def make_distribution(family: str, kw: Mapping[str, float]) -> dist.Distribution:
    if family == "uniform":
        return dist.Uniform(kw["low"], kw["high"])
    if family == "beta":
        return dist.Beta(kw["a"], kw["b"])
    if family == "normal":
        return dist.Normal(kw["loc"], kw["scale"])
    if family == "truncnormal":
        return dist.TruncatedNormal(kw["loc"], kw["scale"], low=kw["low"], high=kw["high"])
    if family == "lognormal":
        return dist.LogNormal(kw["loc"], kw["scale"])
    if family == "halfnormal":
        return dist.HalfNormal(kw["scale"])
    raise ValueError(family)


def _check_num(v, key):
    # -max <= v <= max: finite, not NaN, and no TOML integer too large for a float
    big = sys.float_info.max
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not -big <= v <= big:
        raise PriorError(f"{key}: expected a finite number, got {v!r}")


def _parse_one(name: str, spec, where: str) -> Prior:
    key = f"{where}: priors.{name}"
    if not isinstance(spec, Mapping):
        raise PriorError(f'{key}: expected a table like {{ dist = "uniform", low = 0, high = 1 }}')
    spec = dict(spec)
    family = spec.pop("dist", None)
    if family not in FAMILIES:
        raise PriorError(f"{key}: dist must be one of {', '.join(FAMILIES)}, got {family!r}")
    per = spec.pop("per", None)
    pool = spec.pop("pool", None)
    pool_scale = spec.pop("pool_scale", 0.5)
    if per is not None and not isinstance(per, str):
        raise PriorError(f"{key}.per: expected a column name")
    if pool not in (None, "none", "partial"):
        raise PriorError(f'{key}.pool: expected "partial" or "none", got {pool!r}')
    pool = None if pool == "none" else pool
    if pool and any(isinstance(v, Mapping) for v in spec.values()):
        raise PriorError(
            f"{key}.pool: partial pooling takes one population prior, not a table per group"
        )
    if pool and not per:
        raise PriorError(f'{key}.pool: partial pooling needs per = "<column>"')
    if name == "sigma_obs" and per:
        raise PriorError(f"{key}.per: sigma_obs is one scatter for all rows")
    args = []
    for a in FAMILIES[family]:
        if a not in spec:
            raise PriorError(f"{key}: {family} needs {', '.join(FAMILIES[family])}; missing {a}")
        v = spec.pop(a)
        if isinstance(v, Mapping):  # one value per group label
            if per is None:
                raise PriorError(f"{key}.{a}: a table of values per group needs per")
            for lab, x in v.items():
                _check_num(x, f"{key}.{a}.{lab}")
            args.append((a, tuple((str(lab), float(x)) for lab, x in v.items())))
        else:
            _check_num(v, f"{key}.{a}")
            args.append((a, float(v)))
    if spec:
        raise PriorError(f"{key}.{next(iter(spec))}: unknown argument for {family}")
    lo, hi = SUPPORT[name]
    if family in ("normal", "lognormal", "halfnormal") and name in ("rho", "cos_phi"):
        raise PriorError(f"{key}: {name} lives in [0, 1]; use uniform, beta or truncnormal")
    # Check the arguments of every group (a per-group table) one group at a time.
    labels = [lab for _, v in args if isinstance(v, tuple) for lab, _ in v]
    for lab in dict.fromkeys(labels) or [None]:
        kw = {}
        for k, v in args:
            x = dict(v).get(lab) if isinstance(v, tuple) else v
            if x is not None:
                kw[k] = x
        at = "" if lab is None else f" (group {lab!r})"
        for a in ("scale", "a", "b"):
            if a in kw and kw[a] <= 0:
                raise PriorError(f"{key}.{a}: must be positive, got {kw[a]:g}{at}")
        if "low" in kw and "high" in kw and kw["low"] >= kw["high"]:
            raise PriorError(
                f"{key}: low must be below high, got low = {kw['low']:g} >= "
                f"high = {kw['high']:g}{at}"
            )
        if ("low" in kw and kw["low"] < lo) or ("high" in kw and kw["high"] > hi):
            raise PriorError(
                f"{key}: support [{kw.get('low', lo):g}, {kw.get('high', hi):g}] leaves "
                f"[{lo:g}, {hi:g}]{at}"
            )
        # low = 0 is allowed: the support is then open at 0 (the ridge map sends 0 to
        # log = -inf, no draw is ever exactly 0, and every family's density is finite
        # or integrable there), so uniform(0, 1) means what a PyMC or Stan user expects.
    if isinstance(pool_scale, bool) or not isinstance(pool_scale, (int, float)) or pool_scale <= 0:
        raise PriorError(f"{key}.pool_scale: expected a positive number")
    return Prior(name, family, tuple(args), per, pool, float(pool_scale), source=where)


def parse_priors(table: Mapping, where: str = "<priors>") -> dict[str, Prior]:
    out = {}
    for name, spec in table.items():
        if name not in PARAMETERS:
            raise PriorError(
                f"{where}: priors.{name}: unknown parameter (use {', '.join(PARAMETERS)})"
            )
        out[name] = _parse_one(name, spec, where)
    return out


def load_priors(path: str | Path) -> dict[str, Prior]:
    """Priors from a TOML file: a ``[priors]`` table, or the parameters at top level.

    A file that defines no prior (empty, only comments, an empty ``[priors]``) is a
    PriorError: it would otherwise fix every parameter, or silently mean the defaults.
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_bytes().decode("utf-8"))
    except OSError as e:
        raise PriorError(f"{path}: cannot read priors ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise PriorError(f"{path}: not valid TOML (not UTF-8 at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise PriorError(f"{path}: not valid TOML ({e})") from None
    table = doc.get("priors", doc)
    if not isinstance(table, Mapping):
        raise PriorError(f"{path}: priors: expected a table")
    if not table:  # an empty file (or only comments) is a mistake, not "use the defaults"
        raise PriorError(
            f"{path}: the file has no priors (give at least one of {', '.join(PARAMETERS)}; "
            "for the default priors, leave out --priors)"
        )
    return parse_priors(table, str(path))


#: numpyro distribution -> (family, {argument: attribute}) of the families above.
_NUMPYRO = {
    dist.Uniform: ("uniform", {"low": "low", "high": "high"}),
    dist.Beta: ("beta", {"a": "concentration1", "b": "concentration0"}),
    dist.Normal: ("normal", {"loc": "loc", "scale": "scale"}),
    dist.LogNormal: ("lognormal", {"loc": "loc", "scale": "scale"}),
    dist.HalfNormal: ("halfnormal", {"scale": "scale"}),
}
#: The keys a table takes beside a numpyro ``dist`` (its arguments come from it).
_BESIDE_DIST = ("per", "pool", "pool_scale")


def _distribution_table(d: dist.Distribution, key: str) -> dict:
    """The prior table (``dist`` = family name, arguments) of a numpyro distribution."""
    if isinstance(d, TwoSidedTruncatedDistribution) and type(d.base_dist) is dist.Normal:
        family, args = "truncnormal", {"low": d.low, "high": d.high}
        args |= {"loc": d.base_dist.loc, "scale": d.base_dist.scale}
    elif type(d) in _NUMPYRO:
        family, names = _NUMPYRO[type(d)]
        args = {a: getattr(d, attr) for a, attr in names.items()}
    else:
        known = "Uniform, Beta, Normal, TruncatedNormal(low=, high=), LogNormal, HalfNormal"
        raise PriorError(
            f"{key}: numpyro {type(d).__name__} is not a prior family (numpyro: {known})"
        )
    if d.batch_shape or d.event_shape:
        raise PriorError(
            f"{key}: numpyro {type(d).__name__} has batch shape {d.batch_shape}; a prior "
            "takes scalar arguments (one value per group: a table such as "
            "loc = {clear = -2.8, haze = -1.5} with per)"
        )
    return {"dist": family} | {a: float(np.asarray(v)) for a, v in args.items()}


def as_priors(priors, where: str = "<priors>") -> dict[str, Prior] | None:
    """The priors of :func:`lrfcal.calibrate`: None (the defaults) as is; a TOML path
    (:func:`load_priors`); or a dict from parameter name to a :class:`Prior`, a numpyro
    distribution, or a table as in the TOML file, whose ``dist`` may be a numpyro
    distribution (module docstring). Tables and distributions get the file's checks
    and messages (:func:`parse_priors`, ``where`` in place of the file)."""
    if priors is None:
        return None
    if isinstance(priors, str | os.PathLike):
        return load_priors(priors)
    if not isinstance(priors, Mapping):
        raise PriorError(
            f"{where}: expected a dict of priors or a TOML path, got {type(priors).__name__}"
        )
    out = {}
    for name, spec in priors.items():
        if isinstance(spec, Prior):
            out[name] = spec
            continue
        key = f"{where}: priors.{name}"
        if isinstance(spec, dist.Distribution):
            spec = {"dist": spec}
        if isinstance(spec, Mapping) and isinstance(spec.get("dist"), dist.Distribution):
            extra = [k for k in spec if k != "dist" and k not in _BESIDE_DIST]
            if extra:
                raise PriorError(
                    f"{key}.{extra[0]}: the numpyro distribution gives the arguments; "
                    f"beside it a table takes only {', '.join(_BESIDE_DIST)}"
                )
            spec = _distribution_table(spec["dist"], key) | {
                k: v for k, v in spec.items() if k != "dist"
            }
        out |= parse_priors({name: spec}, where)
    return out


def check_scene(priors: Mapping[str, Prior], scene) -> None:
    """PriorError if a prior names a parameter the scene does not model: an
    ``alpha_per_km`` prior for a scene without ``[atmosphere]`` (a vacuum scene computes
    no attenuation, so there is no extinction to infer; DESIGN.md, "a scene simulates
    only what it names")."""
    pr = priors.get("alpha_per_km")
    if pr is not None and scene.config.atmosphere is None:
        src = pr.source or "<priors>"
        raise PriorError(
            f"{src}: priors.alpha_per_km: the scene {scene.config.source_path} has no "
            "[atmosphere] (vacuum: no extinction to infer); add an [atmosphere] table "
            "with extinction_per_km to the scene, or drop the prior"
        )


def scene_priors(scene) -> dict[str, Prior] | None:
    """The ``[priors]`` table embedded in a scene file, parsed; None if it has none."""
    doc = tomllib.loads(scene.source) if scene.source else {}
    if "priors" not in doc:
        return None
    if not doc["priors"]:
        raise PriorError(
            f"{scene.config.source_path}: [priors]: the table has no priors (give at least "
            f"one of {', '.join(PARAMETERS)}, or remove the table for the default priors)"
        )
    return parse_priors(doc["priors"], scene.config.source_path)


def default_priors(scene, groups: Mapping[str, object] = ()) -> dict[str, Prior]:
    """Defaults when no [priors] is given (README, "Priors"):

    * ``C ~ uniform(0.01, 1)``: K's C is a loss factor in (0, 1];
    * ``rho ~ truncnormal(ρ_scene, 0.05, 0.01, 1)``: reflectance is usually measured;
    * ``cos_phi ~ uniform(0.2, 1)``;
    * ``alpha_per_km ~ lognormal(log α_scene, 1)`` (α_scene: the scene file's
      ``extinction_per_km`` or condition; 0.1 km⁻¹ for a scene without an atmosphere or
      with a visibility), one per ``condition`` when the data have that column;
    * ``sigma_obs ~ halfnormal(0.2)``: 20 % scatter in range.
    """
    p = scene.params
    rho0 = float(p["reflectance"])
    alpha0 = 0.1
    if scene.config.atmosphere == "extinction":
        alpha0 = float(schema.to_file("atmosphere.extinction_per_km", float(p["extinction_per_m"])))
    alpha0 = max(alpha0, 1e-3)  # a floor [1/km] for the lognormal's log, not a unit factor
    out = {
        "C": Prior("C", "uniform", (("low", 0.01), ("high", 1.0))),
        "rho": Prior(
            "rho",
            "truncnormal",
            (("loc", min(max(rho0, 0.02), 0.98)), ("scale", 0.05), ("low", 0.01), ("high", 1.0)),
        ),
        "cos_phi": Prior("cos_phi", "uniform", (("low", 0.2), ("high", 1.0))),
        "alpha_per_km": Prior(
            "alpha_per_km",
            "lognormal",
            (("loc", math.log(alpha0)), ("scale", 1.0)),
            per="condition" if "condition" in groups else None,
        ),
        "sigma_obs": Prior("sigma_obs", "halfnormal", (("scale", 0.2),)),
    }
    return out
