"""The test run's own scheduling (tests/conftest.py): xdist groups handed out costliest
first from recorded test times, and the recorded times saved for a fresh clone
(benchmarks/suite_durations.py). The expected orders are worked out by hand."""

import json
from types import SimpleNamespace

import conftest

from benchmarks import suite_durations as sd


class _Item:
    def __init__(self, nodeid, group=None):
        self.nodeid = nodeid
        self._group = group

    def get_closest_marker(self, name):
        assert name == "xdist_group"
        return SimpleNamespace(args=(self._group,)) if self._group else None


class _Cache:
    def __init__(self, data):
        self.data = data

    def get(self, key, default):
        return self.data.get(key, default)

    def set(self, key, value):
        self.data[key] = value


def _order(items, times, monkeypatch, worker="gw0"):
    monkeypatch.setattr(conftest, "DURATIONS", conftest.ROOT / "no-such-durations.json")
    if worker:
        monkeypatch.setenv("PYTEST_XDIST_WORKER", worker)
    else:
        monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)
    config = SimpleNamespace(cache=_Cache({conftest.DURATIONS_KEY: times}))
    conftest.CostOrder().pytest_collection_modifyitems(config, items)
    return [i.nodeid for i in items]


def test_costliest_group_first_and_each_group_in_its_own_order(monkeypatch):
    items = [
        _Item("tests/a.py::t1"),
        _Item("tests/a.py::t2"),
        _Item("tests/b.py::t1", "ref_a"),
        _Item("tests/c.py::t1"),
        _Item("tests/d.py::t1", "ref_a"),
    ]
    # a: 1 + 2 = 3 s; ref_a (b and d): 0.2 (unknown) + 5 = 5.2 s; c: 4 s
    times = {"tests/a.py::t1": 1.0, "tests/a.py::t2": 2.0, "tests/c.py::t1": 4.0}
    times["tests/d.py::t1"] = 5.0
    assert _order(items, times, monkeypatch) == [
        "tests/b.py::t1",
        "tests/d.py::t1",
        "tests/c.py::t1",
        "tests/a.py::t1",
        "tests/a.py::t2",
    ]


def test_equal_costs_keep_the_file_order_and_one_process_is_left_alone(monkeypatch):
    names = ["tests/b.py::t", "tests/a.py::t", "tests/c.py::t"]
    assert _order([_Item(n) for n in names], {}, monkeypatch) == names  # all 0.2 s
    times = {"tests/c.py::t": 9.0}
    assert _order([_Item(n) for n in names], times, monkeypatch, worker=None) == names


def test_recorded_times_sum_the_phases_and_merge_into_the_cache():
    order = conftest.CostOrder()
    for s in (1.0, 2.5, 0.5):  # setup, call, teardown
        order.pytest_runtest_logreport(SimpleNamespace(nodeid="tests/a.py::t@ref_a", duration=s))
    cache = _Cache({conftest.DURATIONS_KEY: {"tests/old.py::t": 7.0, "tests/a.py::t": 1.0}})
    order.pytest_sessionfinish(SimpleNamespace(config=SimpleNamespace(cache=cache)))
    assert cache.data[conftest.DURATIONS_KEY] == {"tests/old.py::t": 7.0, "tests/a.py::t": 4.0}
    worker = SimpleNamespace(cache=_Cache({}), workerinput={})
    order.pytest_sessionfinish(SimpleNamespace(config=worker))
    assert worker.cache.data == {}  # an xdist worker leaves the recording to the controller


def test_saved_times_keep_the_tests_worth_ordering(tmp_path):
    cached, saved = tmp_path / "durations", tmp_path / "durations.json"
    saved.write_text(json.dumps({"tests/z.py::t": 12.0, "tests/a.py::t": 0.9}))
    cached.write_text(json.dumps({"tests/a.py::t": 3.04, "tests/b.py::t": 0.1}))
    assert sd.save_durations(cached, saved) == 2
    assert json.loads(saved.read_text()) == {"tests/a.py::t": 3.0, "tests/z.py::t": 12.0}
    assert list(json.loads(saved.read_text())) == ["tests/a.py::t", "tests/z.py::t"]
