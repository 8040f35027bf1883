"""Shared pieces of the benchmark scripts (`bench_step`, `bench_sweep`, `bench_topk`,
`bench_scaling`).

- `make_detections`: synthetic [T, M] detections, every slot valid and used;
- `repeat_timed` / `summarize`: wall times of repeated calls, median, IQR, min, max;
- `first_and_median` / `track_variants`: calls side by side in one process (first call and
  the median of alternating rounds), and `mhekf_jax.track` under variants of its keywords on
  a synthetic world at M = 8, 16, 32 (`bench_regimes`, `bench_models`);
- `machine_info`: CPU model, cores, load average, Python/JAX/jaxlib versions, git commit;
- `run_case`: one case in a fresh ``python`` process (own ``PYTHONPATH`` and environment), its
  JSON result collected through a file, peak RSS recorded;
- `write_results`: ``results/<name>.md`` and ``.json``, each written atomically;
- `cli` / `header_md`: the ``--quick`` / ``--out`` flags and the report's first lines.

Nothing model-related lives here: workers call the library (``mhekf_jax.track``, ...). A worker
runs under either tree (this one, or the old commit through ``PYTHONPATH``), so it may only use
the public API both share (`mhekf_jax.track`, `Detections.from_arrays`, `Params`).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results"
IMAGE_SIZE = (640, 480)
MIB = 1024 * 1024


# ---------------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------------


def make_arrays(num_frames: int, num_dets: int, seed: int = 0, image_size=IMAGE_SIZE):
    """Boxes [T, M, 4] (cxcywh), scores [T, M] in [0.3, 1] and the target [T, 4].

    One target on a smooth Lissajous path with slowly breathing size; slot 0 is a close
    detection of it (a few px of noise), the other M - 1 slots are scattered around it (std 60
    px in the centre). Every score passes the default threshold of 0.3, so all M slots are used.
    """
    rng = np.random.default_rng(seed)
    w_img, h_img = image_size
    t = np.arange(num_frames)
    period = max(num_frames, 1)
    target = np.stack(
        [
            w_img / 2 + 0.35 * w_img * np.sin(2 * np.pi * t / period),
            h_img / 2 + 0.30 * h_img * np.sin(4 * np.pi * t / period + 0.5),
            40 + 5 * np.sin(2 * np.pi * t / 90),
            80 + 8 * np.cos(2 * np.pi * t / 70),
        ],
        axis=-1,
    )
    boxes = target[:, None, :] + rng.normal(size=(num_frames, num_dets, 4)) * [60, 60, 10, 20]
    if num_dets:
        boxes[:, 0] = target + rng.normal(size=(num_frames, 4)) * [3, 3, 2, 3]
    boxes[..., 2:] = np.abs(boxes[..., 2:]) + 1.0
    scores = rng.uniform(0.3, 1.0, size=(num_frames, num_dets))
    return boxes, scores, target


def make_detections(num_frames: int, num_dets: int, seed: int = 0, image_size=IMAGE_SIZE):
    """(`mhekf_jax.Detections` [T, M], target [T, 4]) from `make_arrays`."""
    import mhekf_jax as mk

    boxes, scores, target = make_arrays(num_frames, num_dets, seed, image_size)
    return mk.Detections.from_arrays(boxes, scores, image_size=image_size, query="bench"), target


# ---------------------------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------------------------


def tiled(dets, t: int):
    """``dets`` repeated along time (then cut) to ``t`` frames: a longer sequence that looks
    like the real one."""
    k = -(-t // dets.num_frames)
    rep = lambda a: None if a is None else np.concatenate([np.asarray(a)] * k)[:t]  # noqa: E731
    return dets.replace(boxes=rep(dets.boxes), scores=rep(dets.scores), valid=rep(dets.valid))


def repeat_timed(fn, *, min_repeats: int = 5, max_repeats: int = 1000, budget_s: float = 1.0):
    """Wall times (s) of ``fn()``: at least `min_repeats`, then more until `budget_s` is spent."""
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < max_repeats and (
        len(times) < min_repeats or time.perf_counter() - start < budget_s
    ):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def first_and_median(calls: dict, reps: int) -> tuple[dict, dict]:
    """Side by side in one process: each call's first wall time (its compile included), then
    ``reps`` alternating rounds of every call; returns ({name: first s}, {name: median s}).

    ``calls`` maps a name to a function of no arguments returning JAX arrays (waited for).
    """
    import statistics

    import jax

    def timed(fn):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        return time.perf_counter() - t0

    first = {k: timed(f) for k, f in calls.items()}
    runs: dict[str, list[float]] = {k: [] for k in calls}
    for _ in range(reps):
        for k, f in calls.items():
            runs[k].append(timed(f))
    return first, {k: statistics.median(v) for k, v in runs.items()}


def track_variants(
    preset: str, variants: dict, *, frames: int, reps: int, ms=(8, 16, 32)
) -> list[dict]:
    """`mhekf_jax.track` (capacity 16, context 16, `Params.default`, ``outputs=("map_box",)``)
    under each variant's extra keywords ({name: kwargs}), side by side by `first_and_median`,
    on the synthetic ``preset`` world (seed 0) of ``frames`` frames with M detection slots for
    each M of ``ms``. One row per M: ``us_per_frame`` (median) and ``compile_s`` (the first
    call less the median) per variant."""
    import functools

    import mhekf_jax as mk

    rows = []
    for m in ms:
        cfg = mk.synthetic.get_config(preset).replace(num_frames=frames, max_detections=m)
        world = mk.synthetic.simulate(cfg, seed=0)
        dets, gt = world.detections, world.gt_boxes
        p = mk.Params.default(dets.image_size, fps=dets.fps)
        base = dict(capacity=16, context=16, init_box=gt[0], outputs=("map_box",))
        calls = {
            k: functools.partial(mk.track, dets, p, **base, **kw) for k, kw in variants.items()
        }
        first, med = first_and_median(calls, reps)
        rows.append(
            {
                "M": m,
                "T": frames,
                "us_per_frame": {k: 1e6 * med[k] / frames for k in calls},
                "compile_s": {k: first[k] - med[k] for k in calls},
            }
        )
        log(f"M={m}: {rows[-1]}")
    return rows


def run_line(command: str, machine: dict) -> str:
    """ "Command: `...`; <cpu>, <cores> cores, JAX <version>, <date>." for a report's header."""
    return (
        f"Command: `{command}`; {machine['cpu']}, {machine['cores']} cores, JAX "
        f"{machine['jax']}, {machine['date']}."
    )


def summarize(times_s, per: float = 1.0, *, keep_times: bool = True) -> dict:
    """Median, quartiles, IQR, min and max of ``times_s / per`` in µs, with the raw times.

    ``keep_times=False`` leaves the raw times out: for a summary over times that the results
    file already holds per case (the per-round results), so they are not stored twice.
    """
    a = np.asarray(times_s, dtype=np.float64) / per * 1e6
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    out = dict(
        median_us=float(med),
        q1_us=float(q1),
        q3_us=float(q3),
        iqr_us=float(q3 - q1),
        min_us=float(a.min()),
        max_us=float(a.max()),
        repeats=int(a.size),
    )
    if keep_times:
        out["times_s"] = [float(t) for t in times_s]
    return out


def median_ratio(num: list[float], den: list[float]) -> dict:
    """Ratios of paired per-round values (same round = same machine state): median, min, max."""
    r = np.asarray(num, np.float64) / np.asarray(den, np.float64)
    return dict(
        median=float(np.median(r)), min=float(r.min()), max=float(r.max()), rounds=int(r.size)
    )


def fmt_us(x: float | None) -> str:
    if x is None or not np.isfinite(x):
        return "–"
    return f"{x:.3g}" if x < 100 else f"{x:.0f}"


# ---------------------------------------------------------------------------------------------
# Machine
# ---------------------------------------------------------------------------------------------


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit(path: Path | str = ROOT) -> dict:
    def git(*args):
        try:
            return subprocess.run(
                ["git", "-C", str(path), *args], capture_output=True, text=True, timeout=10
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    status = git("status", "--porcelain", "--untracked-files=no")
    return dict(
        commit=git("rev-parse", "HEAD"),
        describe=git("describe", "--always", "--tags"),
        dirty=bool(status),
        dirty_files=status.splitlines()[:20],
    )


def machine_info() -> dict:
    """The machine and software a result was measured on (no JAX backend is started)."""
    import jax
    import jaxlib

    return dict(
        cpu=_cpu_model(),
        cores=os.cpu_count(),
        affinity=len(os.sched_getaffinity(0)),
        load_avg=list(os.getloadavg()),
        platform=platform.platform(),
        python=platform.python_version(),
        jax=jax.__version__,
        jaxlib=jaxlib.__version__,
        numpy=np.__version__,
        git=git_commit(),
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    )


def load_avg() -> float:
    return float(os.getloadavg()[0])


# ---------------------------------------------------------------------------------------------
# Subprocess cases
# ---------------------------------------------------------------------------------------------


def peak_rss_mib() -> float:
    """This process's peak resident set so far (``VmHWM``), MiB."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_case(
    script: str | Path,
    func: str,
    spec: dict,
    *,
    pythonpath: str | None = None,
    env: dict | None = None,
    timeout_s: float = 600.0,
) -> dict:
    """``func(spec)`` of `script` in a fresh Python process; its JSON result, or an error record.

    ``pythonpath`` is put first on the child's ``PYTHONPATH`` (the old tree, say), ``env`` is
    added to its environment. The child writes its result to a temporary file (a pipe line can
    come back cut); its stderr is passed through. Added: ``wall_s`` of the whole process,
    ``peak_rss_mib`` (the child's VmHWM at exit), ``load_before``/``load_after``.
    """
    child_env = dict(os.environ)
    child_env.pop("PYTHONPATH", None)
    if pythonpath:
        child_env["PYTHONPATH"] = pythonpath
    child_env.update({k: str(v) for k, v in (env or {}).items()})
    with tempfile.TemporaryDirectory(prefix="mhekf_bench_") as tmp:
        spec_file, out_file = Path(tmp) / "spec.json", Path(tmp) / "out.json"
        spec_file.write_text(json.dumps(spec))
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--worker",
            str(script),
            func,
            str(spec_file),
            str(out_file),
        ]
        load0, t0 = load_avg(), time.perf_counter()
        try:
            proc = subprocess.run(
                cmd, env=child_env, timeout=timeout_s, cwd=str(ROOT), capture_output=True, text=True
            )
            rc, err = proc.returncode, proc.stderr
        except subprocess.TimeoutExpired as e:
            rc, err = (
                None,
                (e.stderr or b"").decode(errors="replace")
                if isinstance(e.stderr, bytes)
                else (e.stderr or ""),
            )
        wall = time.perf_counter() - t0
        if rc == 0 and out_file.exists():
            res = json.loads(out_file.read_text())
        else:
            why = "timeout" if rc is None else f"exit {rc}"
            res = dict(error=f"{why}: {err.strip()[-2000:]}")
            log(f"  case {func} {spec.get('variant', '')} failed: {res['error'][-600:]}")
    res.update(
        wall_s=wall, load_before=load0, load_after=load_avg(), env=env or {}, pythonpath=pythonpath
    )
    return res


def _worker(script: str, func: str, spec_file: str, out_file: str) -> None:
    mod_spec = importlib.util.spec_from_file_location("bench_case", script)
    mod = importlib.util.module_from_spec(mod_spec)
    mod_spec.loader.exec_module(mod)
    spec = json.loads(Path(spec_file).read_text())
    res = getattr(mod, func)(spec)
    import mhekf_jax

    res["library"] = str(Path(mhekf_jax.__file__).resolve().parent)
    res["peak_rss_mib"] = peak_rss_mib()
    Path(out_file).write_text(json.dumps(res))


def run_rounds(script, func, spec: dict, variants: dict, old, after_round=None) -> list[dict]:
    """``spec["rounds"]`` rounds of one fresh process per variant, the order rotated each round.

    ``variants``: name -> (runs in the old tree?, env, spec entries of that variant). Each case
    gets ``dict(spec, variant=name, **entries)``. ``after_round(r)``, if given, returns more
    results (name -> result) to add to round r.
    """
    names = list(variants)
    rounds = []
    for r in range(spec["rounds"]):
        rnd = {}
        for name in names[r % len(names) :] + names[: r % len(names)]:
            is_old, env, entries = variants[name]
            log(f"round {r + 1}/{spec['rounds']}: {name}")
            rnd[name] = run_case(
                script,
                func,
                dict(spec, variant=name, **entries),
                pythonpath=str(old) if is_old else None,
                env=env,
            )
        if after_round is not None:
            rnd.update(after_round(r))
        rounds.append(rnd)
    return rounds


def loads_of(results) -> list:
    """The load averages before and after each case result of ``results`` (an iterable)."""
    return [x for c in results for x in (c.get("load_before"), c.get("load_after"))]


def warm_jax():
    """Start the backend before any timing."""
    import jax
    import jax.numpy as jnp

    jax.block_until_ready(jnp.zeros(4) + 1.0)


# ---------------------------------------------------------------------------------------------
# The old tree
# ---------------------------------------------------------------------------------------------

# the commit before the one-step change (tagged `before-one-step` where the tag exists)
OLD_TAG = "69ac7bd"
OLD_TREE = Path("/tmp/before")
OLD_CACHE = Path("/tmp/before_cache")


def ensure_old_tree() -> Path | None:
    """The ``before-one-step`` worktree at /tmp/before (created if missing); None if impossible."""
    if (OLD_TREE / "mhekf_jax" / "__init__.py").exists():
        return OLD_TREE
    r = subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(OLD_TREE), OLD_TAG],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        log(f"no old tree: {r.stderr.strip()}")
        return None
    return OLD_TREE


def before_tree(commit: str) -> Path | None:
    """A worktree of ``commit`` at /tmp/mhekf_before_<commit> (created if missing, with this
    tree's optional native kernel copied in, so both trees run the same top-k); None if git
    cannot make it. For the benchmarks that time a change against the commit before it."""
    tree = Path(f"/tmp/mhekf_before_{commit}")
    if (tree / "mhekf_jax" / "__init__.py").exists():
        return tree
    r = subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), commit],
        capture_output=True, text=True,
    )  # fmt: skip
    if r.returncode != 0:
        log(f"no tree of the commit before: {r.stderr.strip()}")
        return None
    for so in (ROOT / "mhekf_jax" / "native").glob("_topk*.so"):
        (tree / "mhekf_jax" / "native" / so.name).write_bytes(so.read_bytes())
    return tree


def renamed_package(tree: Path, alias: str) -> Path:
    """The package of ``tree`` copied as ``alias`` under /tmp/mhekf_pkgs_<alias> (made anew
    each call), every ``mhekf_jax`` of its sources renamed, so that one process can import it
    beside this tree's ``mhekf_jax`` and time both in the same machine state. Its native
    top-k re-exports this tree's (an FFI target registers once per process), so both run the
    same kernel. Returns the folder to put on ``sys.path``."""
    import re
    import shutil

    root = Path(f"/tmp/mhekf_pkgs_{alias}")
    shutil.rmtree(root, ignore_errors=True)
    dest = root / alias
    shutil.copytree(tree / "mhekf_jax", dest, ignore=shutil.ignore_patterns("__pycache__"))
    word = re.compile(r"\bmhekf_jax\b")
    for py in dest.rglob("*.py"):
        py.write_text(word.sub(alias, py.read_text()))
    (dest / "native" / "__init__.py").write_text(
        '"""This tree\'s native top-k (`harness.renamed_package`)."""\n'
        "from mhekf_jax.native import *  # noqa: F403\n"
        "from mhekf_jax.native import _load, available, topk_backend, topk_indices  # noqa: F401\n"
    )
    return root


def before_package(commit: str, alias: str = "mhekf_before"):
    """The package of ``commit`` (`before_tree`) imported beside this tree's as ``alias``
    (`renamed_package`), for the benchmarks that time a change against the commit before it
    in one process."""
    import importlib

    sys.path.insert(0, str(renamed_package(before_tree(commit), alias)))
    return importlib.import_module(alias)


def same_outputs(a, b) -> bool:
    """Whether two output tuples (a `Track`, a `SmoothResult`, ...) are equal field by field,
    bit for bit (NaN equal to NaN), a None field only to None."""
    return all(
        (x is None) == (y is None)
        and (x is None or np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True))
        for x, y in zip(a, b, strict=True)
    )


def old_env(step: str) -> dict:
    return dict(MHEKF_STEP=step, MHEKF_JAX_CACHE=str(OLD_CACHE))


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_results(name: str, payload: dict, markdown: str, out_dir: Path | str = RESULTS):
    """``<out_dir>/<name>.json`` and ``.md``, each written to a temporary file then renamed."""
    out_dir = Path(out_dir)
    _atomic_write(
        out_dir / f"{name}.json", json.dumps(payload, separators=(",", ":"), default=str) + "\n"
    )
    _atomic_write(out_dir / f"{name}.md", markdown.rstrip() + "\n")
    log(f"wrote {out_dir / name}.md and .json")


def cli(description: str):
    """``--quick`` and ``--out``; returns (args, command line, start time)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true", help="small smoke-test grid (< 1 minute)")
    ap.add_argument("--out", default=str(RESULTS), help="results folder")
    args = ap.parse_args()
    return (
        args,
        "python " + " ".join([os.path.relpath(sys.argv[0], ROOT)] + sys.argv[1:]),
        time.perf_counter(),
    )


def result_name(script: str, quick: bool) -> str:
    return Path(script).stem + ("_quick" if quick else "")


def header_md(
    title: str, question: str, command: str, machine: dict, wall_s: float, loads: list[float]
) -> str:
    g = machine["git"]
    dirty = " (working tree modified)" if g["dirty"] else ""
    loads = [x for x in loads if x is not None]
    load_line = (
        f"1-min load average during the run: {min(loads):.2f}–{max(loads):.2f} on "
        f"{machine['cores']} cores"
        if loads
        else ""
    )
    return "\n".join(
        [
            f"# {title}",
            "",
            f"**Question:** {question}",
            "",
            f"- command: `{command}` ({wall_s / 60:.1f} min)",
            f"- commit: `{g['commit'][:12]}` ({g['describe']}){dirty}",
            f"- machine: {machine['cpu']}, {machine['cores']} cores, {machine['platform']}",
            f"- Python {machine['python']}, jax {machine['jax']}, jaxlib {machine['jaxlib']}, "
            f"numpy {machine['numpy']}; date {machine['date']}",
            f"- {load_line}" if load_line else "",
            "",
        ]
    )


def errors_md(rounds: list[dict], keep: int = 300) -> list[str]:
    """An "Errors" section (the last ``keep`` characters of each failed case's error), or []."""
    errors = [
        f"{name}: {res['error'][-keep:]}"
        for rnd in rounds
        for name, res in rnd.items()
        if "error" in res
    ]
    return ["", "## Errors", ""] + [f"- {e}" for e in errors] if errors else []


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


if __name__ == "__main__" and len(sys.argv) == 6 and sys.argv[1] == "--worker":
    _worker(*sys.argv[2:])
