"""Test-wide JAX set-up. XLA_FLAGS and x64 are set *before* JAX is imported, so every
test sees the same two host devices (multi-chain and sharding tests need them)."""

import os

os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
).strip()
os.environ.setdefault("JAX_ENABLE_X64", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
# One persistent XLA compilation cache for the whole test run, shared by the pytest-xdist
# workers and by every child process they start (CLI commands, notebook kernels, the
# benchmark harness, the fresh-venv package test): JAX reads JAX_COMPILATION_CACHE_DIR at
# start-up, and a program one process compiled is read back by the others. It lives in
# .pytest_cache/xla, so `make test-slow` after `make test` (CI), or the next run, reuses
# what the first compiled; `make clean` or `pytest --cache-clear` empties it. A folder the
# user set is kept. The CLI then leaves its own ~/.cache/lrfcal/xla alone.
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(_ROOT, ".pytest_cache", "xla"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import json  # noqa: E402
import pathlib  # noqa: E402

import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

import lrfcal  # noqa: E402
from lrfcal.inference.priors import load_priors  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
DATA = ROOT / "data"

#: An extended target in clear air, seen at 1534 nm (V's wavelength) with a noise model
#: (P_d < 1); the weather is V's (20 °C, 101.325 kPa, 50 % RH) and the LRF assumes
#: n = 1.0002 (a fixed setting). Used by the range report and `lrfcal range --json` tests.
REFRACTION_SCENE = """\
name = "refraction"
[transmitter]
pulse_energy_J = 3e-4
divergence_half_angle_mrad = 0.5
wavelength_nm = 1534
[receiver]
aperture_diameter_mm = 21
nei_photons = 300
threshold_factor = 6
[target]
reflectance = 0.3
[atmosphere]
extinction_per_km = 0.05
temperature_C = 20
pressure_kPa = 101.325
relative_humidity = 0.5
assumed_refractive_index = 1.0002
"""

settings.register_profile(
    "ci",
    max_examples=200,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "fuzz",
    max_examples=2000,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=20000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# Tolerances are keyed by dtype where they are used, each with its derivation (e.g.
# tests/physics/test_hard_cases.py RMAX_RTOL and LOG_RTOL, tests/reference.py LOG_G_RTOL_F32).


# ------------------------------------------------------------------ dtype promotion
# Tests run under jax_numpy_dtype_promotion="strict", so that an accidental
# float32/float64 or int/float mix in lrfcal's own JAX code fails loudly. The exception:
# a test module that runs numpyro's samplers sets ``DTYPE_PROMOTION = "standard"`` at its
# top (and a single test, ``@pytest.mark.standard_promotion``; a shared fixture, a
# ``with jax.numpy_dtype_promotion("standard")``), because numpyro mixes int64 and
# float64 itself: its NUTS tree building (numpyro/infer/hmc.py, ``_nuts_next``) and its
# TruncatedNormal log density (numpyro/distributions/truncated.py,
# ``_log_diff_tail_probs``) raise TypePromotionError under "strict". The global default stays
# "standard" so that session-wide fixtures (a shared posterior) can sample; each module
# switches to its own mode before its own fixtures run (an autouse module fixture runs
# first in its scope).
@pytest.fixture(autouse=True, scope="module")
def _module_dtype_promotion(request):
    mode = getattr(request.module, "DTYPE_PROMOTION", "strict")
    with jax.numpy_dtype_promotion(mode):
        yield


@pytest.fixture(autouse=True)
def _test_dtype_promotion(request):
    if request.node.get_closest_marker("standard_promotion"):
        with jax.numpy_dtype_promotion("standard"):
            yield
    else:
        yield


# ------------------------------------------------------------ parallel runs (xdist)
#: Session fixtures worth computing once per run, by xdist group: the modules using one
#: share a worker (the shared posterior of reference problem (a); the whole benchmark run).
SHARED_SESSION_FIXTURES = {
    "ref_a": ("ref_posterior", "ref_posterior_path"),
    "bench_tiny": ("bench_tiny",),
}


#: Tests marked slow by their id (parametrized cases included): tests/slow_tests.txt.
SLOW_IDS = ROOT / "tests" / "slow_tests.txt"


def _mark_listed_slow(config, items):
    listed = {
        line.strip()
        for line in SLOW_IDS.read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    ids = {item.nodeid for item in items}
    if not config.args or [str(a) for a in config.args] == ["tests"]:  # the whole suite
        stale = sorted(listed - ids)
        if stale:
            raise pytest.UsageError(f"tests/slow_tests.txt: no such test: {', '.join(stale)}")
    for item in items:
        if item.nodeid in listed:
            item.add_marker(pytest.mark.slow)


#: Seconds per test id (setup + call + teardown) of earlier runs: every run records its
#: own in pytest's cache (key ``lrfcal/durations``, over those of earlier runs), on top of
#: the checked-in tests/durations.json, which `make durations` rewrites from that cache.
DURATIONS = ROOT / "tests" / "durations.json"
DURATIONS_KEY = "lrfcal/durations"
#: A test with no recorded time counts as this many seconds.
UNKNOWN_SECONDS = 0.2


def known_durations(config) -> dict[str, float]:
    known = json.loads(DURATIONS.read_text()) if DURATIONS.exists() else {}
    if getattr(config, "cache", None) is not None:
        known.update(config.cache.get(DURATIONS_KEY, {}))
    return known


class CostOrder:
    """Under ``--dist loadgroup --no-loadscope-reorder`` (``make test``, ``make
    test-slow``), pytest-xdist hands out the groups in collection order: this puts the
    groups with the most recorded seconds first, so that no long group starts last while
    the other worker idles (longest-processing-time-first). It also records each test's
    time for the next run."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @pytest.hookimpl(trylast=True)  # after -m and -k deselected, after the group marks
    def pytest_collection_modifyitems(self, config, items):
        if not os.environ.get("PYTEST_XDIST_WORKER"):
            return  # one process: the order of the files
        known = known_durations(config)

        def group(item):
            mark = item.get_closest_marker("xdist_group")
            return mark.args[0] if mark and mark.args else item.nodeid.split("::", 1)[0]

        cost: dict[str, float] = {}
        for item in items:
            g = group(item)
            cost[g] = cost.get(g, 0.0) + known.get(item.nodeid, UNKNOWN_SECONDS)
        first = {}
        for i, item in enumerate(items):
            first.setdefault(group(item), i)
        items.sort(key=lambda item: (-cost[group(item)], first[group(item)]))

    def pytest_runtest_logreport(self, report):
        nodeid = report.nodeid.split("@", 1)[0]
        self.seconds[nodeid] = self.seconds.get(nodeid, 0.0) + report.duration

    def pytest_sessionfinish(self, session):
        config = session.config
        if hasattr(config, "workerinput") or getattr(config, "cache", None) is None:
            return  # an xdist worker: the controller records the reports it receives
        if self.seconds:
            known = config.cache.get(DURATIONS_KEY, {})
            known.update({k: round(v, 2) for k, v in self.seconds.items()})
            config.cache.set(DURATIONS_KEY, known)


def pytest_configure(config):
    config.pluginmanager.register(CostOrder(), "lrfcal-cost-order")


@pytest.hookimpl(tryfirst=True)  # before -m deselects and xdist reads the group marks
def pytest_collection_modifyitems(config, items):
    """The tests listed in tests/slow_tests.txt get the slow mark. Under pytest-xdist with
    ``--dist loadgroup`` (``make test``): each test module runs whole on one worker, so
    its module fixtures and module-level jits compile once, and all modules that use one
    of SHARED_SESSION_FIXTURES go to one worker, so it is computed once."""
    _mark_listed_slow(config, items)
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return

    def module(item):
        return item.nodeid.split("::", 1)[0]

    group = {}
    for item in items:
        used = set(getattr(item, "fixturenames", ()))
        for name, fixtures in SHARED_SESSION_FIXTURES.items():
            if used & set(fixtures):
                group.setdefault(module(item), name)
    for item in items:
        name = module(item)
        item.add_marker(pytest.mark.xdist_group(group.get(name, name)))


class CompileCounter:
    """Counts XLA backend compilations while active (``with compiles: ...``; then
    ``compiles.n``). One listener for the whole session: JAX has no way to remove one."""

    EVENT = "/jax/core/compile/backend_compile_duration"

    def __init__(self):
        self.n, self.active = 0, False
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event, duration, **kw):
        if self.active and event == self.EVENT:
            self.n += 1

    def __enter__(self):
        self.n, self.active = 0, True
        return self

    def __exit__(self, *exc):
        self.active = False


@pytest.fixture(scope="session")
def compiles():
    """A :class:`CompileCounter` shared by every test of this process."""
    return CompileCounter()


@pytest.fixture(scope="session")
def models_dir():
    return MODELS


@pytest.fixture(scope="session")
def data_dir():
    return DATA


@pytest.fixture(scope="session")
def bench_tiny(tmp_path_factory):
    """One real benchmark run at the smallest sizes (``lrfcal bench --tiny``, through the
    CLI entry point), shared by the benchmark and notebook tests: its folder."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("bench")
    proc = subprocess.run(
        [sys.executable, "-m", "lrfcal.cli", "bench", "--tiny", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1800,
        env={k: v for k, v in os.environ.items() if k != "XLA_FLAGS"},
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    return out


#: The cheapest knob of the benchmark harness (seconds): the fast suite's check of the
#: CSV schema; every knob runs in ``bench_tiny`` (slow).
FAST_KNOB = "forward"


@pytest.fixture(scope="session")
def bench_fast_knob(tmp_path_factory):
    """``lrfcal bench --tiny --knob forward`` in this process (through lrfcal.cli.main):
    its folder, holding forward.csv and forward_pareto.png."""
    from lrfcal.cli import main

    out = tmp_path_factory.mktemp("bench_fast")
    flags = os.environ.get("XLA_FLAGS")  # the bench sets host devices for its children
    try:
        assert main(["bench", "--tiny", "--knob", FAST_KNOB, "--out", str(out)]) == 0
    finally:
        os.environ["XLA_FLAGS"] = flags or ""
    return out


# ------------------------------------------------- decision tools (tests/decisions/)
# One small posterior of the bundled reference problem (a) (Kruapech scene, three
# conditions; truth C = 0.3, rho = 0.21, cos phi = 0.5, data/README.md), fitted once per
# session and shared by the design, availability, plan and compare tests.
# init_at_map=False skips the MAP start: its compile costs more than these short runs
# 2 x 500 draws: its gate passes with a margin (R-hat 1.0035; 2 x 300 gave 1.011 > 1.01)
SMALL_NUTS = {
    "chains": 2,
    "draws": 500,
    "warmup": 300,
    "progress": False,
    "init_at_map": False,
    "prior_draws": 200,
}


@pytest.fixture(scope="session")
def ref_scene():
    return lrfcal.load_scene(MODELS / "kruapech2010.toml")


@pytest.fixture(scope="session")
def ref_posterior(ref_scene):
    """Posterior of reference problem (a): C, rho and cos phi scalar, alpha per condition."""
    obs = lrfcal.load_observations(DATA / "ref_a_kruapech_visibility.csv")
    priors = load_priors(MODELS / "kruapech2010_priors.toml")
    with jax.numpy_dtype_promotion("standard"):  # numpyro samples (see above)
        return lrfcal.calibrate(ref_scene, obs, priors, sampler="nuts", seed=0, **SMALL_NUTS)


@pytest.fixture(scope="session")
def ref_posterior_path(ref_posterior, tmp_path_factory):
    return lrfcal.write_posterior(ref_posterior, tmp_path_factory.mktemp("ref_a") / "ref_a.nc")
