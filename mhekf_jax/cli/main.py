"""The ``mhekf`` command: `build_parser` and `main`; each sub-command is its own module.

::

    mhekf demo   [-o DIR] [--frames T] [--size WxH] [--seed S]
    mhekf detect VIDEO --query TEXT [--detector NAME] -o DETS
    mhekf track  DETS -o TRACK [--capacity N] [--assoc pda|paper] [--set name=value ...]
                 [--init-box x,y,w,h | --init-from-gt GT]
                 [--model cv|log_size|detector_bias]
                 [--no-adapt | --adapt-evidence target|frame|blend]
    mhekf track  DETS --all -o tracks.txt [--objects K] [--online] [--max-gap S] [--no-adapt]
    mhekf render VIDEO DETS TRACK -o OUT.mp4 [--side-by-side] [--gt GT] [--trajectory PNG]
    mhekf render VIDEO DETS TRACKS --all -o OUT.mp4
    mhekf eval   TRACK --gt GT [--id N] [--dets DETS] [--json OUT]
    mhekf eval   --mot RESULTS --gt GT.txt [--json OUT]
    mhekf sweep  ...  (see ``mhekf sweep --help``)
    mhekf --version   (the version, and which top-k the CPU uses)

The sub-commands are the modules `COMMANDS` of this package (`mhekf_jax.cli.demo`, ``detect``,
``track``, ``render``, ``eval``, ``sweep``), each with ``add_parser(subparsers, common)``, which
adds its parser (``common``: the options every command shares, such as ``--quiet``) and makes
``run`` its handler, and ``run(args) -> int``. What they share is in `mhekf_jax.cli.common`;
`mhekf_jax.cli.process` makes the process-wide XLA:CPU settings of a command, first thing in
`main`.

Conventions of every sub-command: ``--help`` shows an example; progress goes to stderr
(``--quiet`` silences it); outputs are written atomically (a temporary file renamed into
place), so an interrupted run never leaves a partial file. Exit status: 0 done, 1 runtime
failure (a detector that cannot run, a write that fails), 2 bad usage or bad input (a missing
file, an unreadable video, malformed detections, an unknown option value). Errors are one line
``mhekf <cmd>: error: ...`` on stderr, without a traceback (set ``MHEKF_TRACEBACK=1`` to see
one; `mhekf_jax.settings` reads it once, at import). Ctrl-C ends a command with status 130.

Example:
    >>> main(["eval", "/nonexistent.json", "--gt", "/nonexistent.txt"])
    2
"""

from __future__ import annotations

import argparse
import sys
import traceback

from mhekf_jax import settings
from mhekf_jax.cli import demo, detect, process, render, sweep, track
from mhekf_jax.cli import eval as eval_command
from mhekf_jax.cli.common import CLIError, Formatter, Parser, example, one_line

__all__ = ["COMMANDS", "build_parser", "main"]

COMMANDS = (demo, detect, track, render, eval_command, sweep)
"""The sub-command modules, in the order of ``mhekf --help``: each has ``add_parser`` and
``run``."""


class _Version(argparse.Action):
    """``--version``: the package version and, on a second line, the CPU's top-k backend."""

    def __init__(
        self,
        option_strings,
        dest=argparse.SUPPRESS,
        default=argparse.SUPPRESS,
        help="show program's version number and exit",
    ):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from mhekf_jax import __version__
        from mhekf_jax.native import topk_backend

        print(f"mhekf-jax {__version__}\n{topk_backend()}")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    """The ``mhekf`` argument parser with all sub-commands (`COMMANDS`)."""
    parser = Parser(
        prog="mhekf",
        formatter_class=Formatter,
        description="Turn noisy open-vocabulary detections into one smooth track "
        "(a multi-hypothesis extended Kalman filter in JAX).",
        epilog=example("mhekf demo -o demo/       # offline: synthetic scene, no weights"),
    )
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    common.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="compile everything afresh and keep nothing (demo, track and sweep otherwise keep "
        "their compiled programs in ~/.cache/mhekf-jax; MHEKF_COMPILE_CACHE=0 does the same, "
        "MHEKF_COMPILE_CACHE=DIR moves it)",
    )
    for command in COMMANDS:
        command.add_parser(sub, common)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``mhekf`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        print(
            "mhekf: error: a command is required: demo, detect, track, render, eval, sweep "
            "(see 'mhekf --help')",
            file=sys.stderr,
        )
        return 2
    prog = f"mhekf {args.command}"
    process.quiet_ffmpeg()
    process.configure_process(args.command)  # before any JAX computation: see its docstring
    process.configure_compile_cache(args.command, not args.no_compile_cache)
    try:
        return int(args.func(args) or 0)
    except CLIError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return e.code
    except MemoryError as e:
        from mhekf_jax.core.memory import InsufficientMemoryError

        if not isinstance(e, InsufficientMemoryError):  # a real out-of-memory failure
            return _runtime_failure(prog, e)
        # refused before allocating: the sizes asked for are too big, bad input
        print(f"{prog}: error: {e.message(_flag(e.knob))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `mhekf eval ... | head -1`
        return 0
    except Exception as e:
        return _runtime_failure(prog, e)


def _runtime_failure(prog: str, e: BaseException) -> int:
    """A runtime failure: one line (a traceback only on request), exit status 1."""
    if settings.TRACEBACK:
        traceback.print_exception(e)
    print(f"{prog}: error: {type(e).__name__}: {one_line(e)}", file=sys.stderr)
    return 1


def _flag(knob: str) -> str:
    """The command-line flag of a library knob (``"chunk_size"`` -> ``"--chunk-size"``)."""
    name = knob.split(" (")[0]
    return "--" + name.replace("_", "-")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
