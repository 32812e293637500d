"""Rewrite the slowest-tests table of docs/contributing.md from a run of the test suite.

    python benchmarks/suite_durations.py -- -m "not slow" -n 2 --dist loadgroup
    python benchmarks/suite_durations.py --from pytest-output.txt

The first form runs pytest (the arguments after ``--``, plus ``--durations=15``) and
fails with pytest's status if any test failed, leaving the page alone; the second reads
the output of a run already made. The table goes between the ``durations:start`` and
``durations:end`` markers, headed by the date, the core count, the load average before
the run, the run's wall time and its closing summary line. ``make durations`` runs the
first form on the fast suite.

Every test run records each test's seconds in pytest's cache (tests/conftest.py). After
a run (not with ``--from``), this also rewrites tests/durations.json from that cache:
every test of 0.3 s or more, fast and slow, as last measured in this tree. A fresh clone
orders the xdist groups costliest first from it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "contributing.md"
START, END = "<!-- durations:start -->", "<!-- durations:end -->"
N = 15
CACHED = REPO / ".pytest_cache" / "v" / "lrfcal" / "durations"
SAVED = REPO / "tests" / "durations.json"
KEEP_SECONDS = 0.3

_ROW = re.compile(r"^\s*(\d+(?:\.\d+)?)s\s+(setup|call|teardown)\s+(\S.*?)\s*$")
_SUMMARY = re.compile(r"^=+ (.*\b(?:passed|failed|error|errors)\b.*) =+$")


def parse(text: str, n: int = N) -> tuple[list[tuple[float, str, str]], str]:
    """The slowest ``n`` (seconds, phase, test id) rows of pytest's durations report, and
    its closing summary line (without the ``=``)."""
    rows: list[tuple[float, str, str]] = []
    in_table = False
    summary = ""
    for line in text.splitlines():
        if re.match(r"^=+ slowest (\d+ )?durations =+$", line):
            in_table = True
            continue
        if in_table:
            m = _ROW.match(line)
            if m:
                rows.append((float(m.group(1)), m.group(2), m.group(3)))
            elif line.startswith("="):
                in_table = False
        m = _SUMMARY.match(line)
        if m:
            summary = m.group(1)
    if not rows:
        raise SystemExit("error: no 'slowest durations' table in the pytest output")
    rows.sort(key=lambda r: -r[0])
    return rows[:n], summary


def table(rows, summary: str, wall_s: float | None, load: str) -> str:
    when = datetime.date.today().isoformat()
    wall = f", wall time {wall_s:.0f} s" if wall_s is not None else ""
    head = [
        f"Measured {when} on {os.cpu_count()} cores, load average {load} before the run"
        f"{wall}: {summary or 'summary line not found'}.",
        "",
        "| seconds | phase | test |",
        "| ---: | --- | --- |",
    ]
    return "\n".join(head + [f"| {s:.1f} | {p} | `{t}` |" for s, p, t in rows])


def rewrite(page: Path, body: str) -> None:
    text = page.read_text()
    if START not in text or END not in text:
        raise SystemExit(f"error: {page}: the markers {START} and {END} are missing")
    before, rest = text.split(START, 1)
    _, after = rest.split(END, 1)
    tmp = page.with_name(f".{page.name}.tmp")
    tmp.write_text(f"{before}{START}\n{body}\n{END}{after}")
    os.replace(tmp, page)


def save_durations(cached: Path = CACHED, saved: Path = SAVED) -> int:
    """tests/durations.json from the durations pytest's cache holds (over the saved ones):
    the tests of ``KEEP_SECONDS`` or more, sorted by id. The number of tests written."""
    known = json.loads(saved.read_text()) if saved.exists() else {}
    if cached.exists():
        known.update(json.loads(cached.read_text()))
    keep = {k: round(v, 1) for k, v in sorted(known.items()) if v >= KEEP_SECONDS}
    tmp = saved.with_name(f".{saved.name}.tmp")
    tmp.write_text(json.dumps(keep, indent=0) + "\n")
    os.replace(tmp, saved)
    return len(keep)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    pytest_args = argv[argv.index("--") + 1 :] if "--" in argv else []
    own = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="source", help="read this pytest output instead of running")
    ap.add_argument("--page", default=str(PAGE))
    args = ap.parse_args(own)
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    wall = None
    if args.source:
        text = Path(args.source).read_text()
        m = re.search(r"^real\s+(\d+)m([\d.]+)s", text, re.M)  # bash's `time`, if there
        wall = 60 * int(m.group(1)) + float(m.group(2)) if m else None
        m = re.search(r"load average: ([\d.]+), ([\d.]+), ([\d.]+)", text)
        load = " ".join(m.groups()) if m else "unknown"
    else:
        cmd = [sys.executable, "-m", "pytest", *pytest_args, f"--durations={N}"]
        print("+", " ".join(cmd), flush=True)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
        wall = time.perf_counter() - t0
        text = proc.stdout
        sys.stdout.write(text)
        if proc.returncode != 0:
            print(f"error: pytest exited {proc.returncode}; {args.page} left alone")
            return proc.returncode
    rows, summary = parse(text)
    rewrite(Path(args.page), table(rows, summary, wall, load))
    print(f"wrote the {len(rows)} slowest tests to {args.page}")
    if not args.source:
        print(f"wrote {save_durations()} test times to {SAVED.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
