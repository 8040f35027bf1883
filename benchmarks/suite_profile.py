"""Where the test suite's time goes: a pytest plugin that records, per test, JAX's tracing,
lowering and XLA compile time (through `jax.monitoring`'s duration events) and each compile's
function name; and a summary of the records.

Run (from the repository root; the plugin is loaded with ``-p``, so nothing in ``tests/``
changes)::

    PYTHONPATH=benchmarks SUITE_PROFILE=/tmp/prof CI=true python3 -m pytest -n 2 -q -p suite_profile
    python3 benchmarks/suite_profile.py /tmp/prof

Each worker writes ``<SUITE_PROFILE>/<worker>.json``. The summary prints the suite's totals,
the function names whose compiles cost most, and the test files by wall time with their
compile, trace and lower time. Used for ``results/bench_suite.md`` ("Where the suite's time
goes").
"""

from __future__ import annotations

import collections
import json
import os
import sys
import time
from pathlib import Path

import pytest

COMPILE = "/jax/core/compile/backend_compile_duration"
TRACE = "/jax/core/compile/jaxpr_trace_duration"
LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"

_current = [None]  # the running test's node id
_tests: dict = collections.defaultdict(collections.Counter)
_functions: dict = collections.defaultdict(lambda: [0, 0.0])


def _listener(event, duration, fun_name=None, **_):
    if _current[0] is None:
        return
    _tests[_current[0]][event] += duration
    if event == COMPILE:
        _tests[_current[0]]["compiles"] += 1
        _functions[fun_name][0] += 1
        _functions[fun_name][1] += duration


def pytest_configure(config):
    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(_listener)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current[0] = item.nodeid
    start = time.perf_counter()
    yield
    _tests[item.nodeid]["wall"] += time.perf_counter() - start
    _current[0] = None


def pytest_sessionfinish(session):
    out = Path(os.environ.get("SUITE_PROFILE", "suite_profile"))
    out.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    record = {"tests": _tests, "functions": dict(_functions)}
    (out / f"{worker}.json").write_text(json.dumps(record))


def summarise(folder: Path, top: int = 25) -> None:
    tests: dict = {}
    functions: dict = collections.defaultdict(lambda: [0, 0.0])
    for path in sorted(folder.glob("*.json")):
        record = json.loads(path.read_text())
        tests.update(record["tests"])
        for name, (n, s) in record["functions"].items():
            functions[name][0] += n
            functions[name][1] += s
    total = collections.Counter()
    files: dict = collections.defaultdict(collections.Counter)
    for nodeid, t in tests.items():
        total.update(t)
        files[nodeid.split("::")[0]].update(t)
    print(
        f"{len(tests)} tests, {total['wall']:.0f} test-seconds; compile {total[COMPILE]:.0f} s "
        f"({int(total['compiles'])} compiles), lower {total[LOWER]:.0f} s, "
        f"trace {total[TRACE]:.0f} s"
    )
    print("\ncompile time by function:")
    for name, (n, s) in sorted(functions.items(), key=lambda kv: -kv[1][1])[:top]:
        print(f"  {s:7.1f} s  {n:5d} x  {name}")
    print("\ntest files by wall time (compile / trace / lower):")
    for name, t in sorted(files.items(), key=lambda kv: -kv[1]["wall"])[:top]:
        print(
            f"  {t['wall']:6.1f} s  {t[COMPILE]:5.1f} / {t[TRACE]:4.1f} / {t[LOWER]:4.1f}  "
            f"{int(t['compiles']):5d} compiles  {name}"
        )


if __name__ == "__main__":
    summarise(Path(sys.argv[1] if len(sys.argv) > 1 else "suite_profile"))
