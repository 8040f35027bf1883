"""Progress of long loops on stderr, drawn by tqdm.

Every long library call (`mhekf_jax.detect.detect_frames`, `mhekf_jax.viz.render.render_video`,
`mhekf_jax.viz.demo.run_demo`, `mhekf_jax.analysis.sweep.sweep`, `mhekf_jax.analysis.fit.fit`)
takes ``progress: bool | None = None`` and passes it to a `Bar`. What the bar writes depends on
that value and on whether the stream is a terminal (its ``isatty()``):

============================  ================================  ==============================
``progress``                  terminal                          log file, pipe, notebook
============================  ================================  ==============================
``None`` (auto, the default)  tqdm's bar                        nothing
``True``                      tqdm's bar                        summary lines (end, each 60 s)
``False``                     nothing                           nothing
============================  ================================  ==============================

The bar (tqdm's) shows done / total, percent, rate and the time left, redrawn in place at most
every 0.1 s. Away from a terminal nothing is redrawn, so no carriage return ever reaches a log:
with ``progress=True`` one line is written when the loop ends normally, such as
``rendering 40/40 frames in 00:03 (12.5 frames/s)`` (and one such line of the counts so far
every minute of a long loop), and nothing more when it ends by an exception
(the error says what happened). The ``mhekf`` commands pass ``progress=True``, or ``False``
with ``--quiet``.

Example:
    >>> import io
    >>> log = io.StringIO()
    >>> with Bar(3, "work", unit="items", progress=True, stream=log) as bar:
    ...     for _ in range(3):
    ...         bar.update()
    >>> log.getvalue().startswith("work 3/3 items in 00:00")
    True
"""

from __future__ import annotations

import functools
import os
import sys
import time
from typing import TextIO

__all__ = ["Bar", "is_terminal"]


def is_terminal(stream) -> bool:
    """Whether ``stream`` is an interactive terminal (False for files, pipes, closed streams)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


# tqdm's default layout, with the rate always in items per second ("0.25 frames/s", never
# "4.00s/frames", which tqdm switches to below one item a second)
_WITH_TOTAL = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}, {rate_noinv_fmt}{postfix}]"
_NO_TOTAL = "{l_bar}{n_fmt}{unit} [{elapsed}, {rate_noinv_fmt}{postfix}]"


@functools.cache
def _tqdm_class():
    from tqdm import tqdm

    class _Tqdm(tqdm):
        # no monitor thread: `Bar` checks the time on every update (miniters=1)
        monitor_interval = 0

    return _Tqdm


def _sized(stream) -> bool:
    """Whether ``stream`` reports a usable terminal size (a pty nobody sized reports 0 x 0,
    which tqdm would take as room for nothing)."""
    try:
        cols, rows = os.get_terminal_size(stream.fileno())
    except (AttributeError, ValueError, OSError):
        return False
    return cols >= 20 and rows >= 2


def _rate(value: float) -> str:
    return f"{value:.1f}" if value >= 10 else f"{value:.3g}"


class Bar:
    """Progress of one loop: tqdm's bar on a terminal, at most one line elsewhere.

    Args:
        total: the number of items expected (None or 0: unknown).
        desc: what is being done (``"rendering"``, ``"detect [hog]"``), shown first.
        unit: the name of the items (``"frames"``, ``"steps"``).
        progress: None (auto): a bar on a terminal, else nothing; True: a bar on a terminal,
            else one summary line at the end; False: nothing. See the module docstring.
        stream: where to write (default: ``sys.stderr`` at construction).
        mininterval: least seconds between two redraws of the bar.
        log_interval: with ``progress=True`` away from a terminal, a plain line of the counts so
            far every ``log_interval`` seconds (so a long job in a batch log shows it is alive),
            besides the summary line at the end.

    Attributes:
        mode: ``"bar"``, ``"summary"`` or ``"off"``.

    Raises:
        TypeError: ``progress`` is not None, True or False.
    """

    def __init__(
        self,
        total: int | None = None,
        desc: str = "",
        *,
        unit: str = "it",
        progress: bool | None = None,
        stream: TextIO | None = None,
        mininterval: float = 0.1,
        log_interval: float = 60.0,
    ):
        if progress is not None and progress not in (True, False):
            raise TypeError(f"progress must be None, True or False, got {progress!r}")
        self.stream = sys.stderr if stream is None else stream
        self.total = int(total) if total else None
        self.desc = desc
        self.unit = unit
        self.n = 0
        self._postfix = ""
        self._start = time.monotonic()
        self._log_interval = float(log_interval)
        self._last_line = self._start
        self._closed = False
        self._tqdm = None
        if progress is False:
            self.mode = "off"
        elif is_terminal(self.stream):
            self.mode = "bar"
            self._tqdm = _tqdm_class()(
                total=self.total,
                desc=desc or None,
                unit=f" {unit}",  # "12 frames", "3.2 frames/s"
                file=self.stream,
                mininterval=mininterval,
                miniters=1,
                leave=True,
                # follow the terminal's width, or 80 columns where it reports none
                **({"dynamic_ncols": True} if _sized(self.stream) else {"ncols": 79, "nrows": 24}),
                bar_format=_WITH_TOTAL if self.total else _NO_TOTAL,
            )
        else:
            self.mode = "summary" if progress else "off"

    @property
    def active(self) -> bool:
        """Whether anything will be written (so callers can skip work done only for it)."""
        return self.mode != "off"

    def update(self, n: int = 1) -> None:
        """Count ``n`` more items done (the bar redraws when due)."""
        self.n += n
        if self._tqdm is not None:
            try:
                self._tqdm.update(n)
            except (OSError, ValueError):  # a closed or broken stream must not stop the work
                self._tqdm.disable = True
        elif self.mode == "summary":
            now = time.monotonic()
            if now - self._last_line >= self._log_interval:
                self._last_line = now
                self.write(self.summary())

    def set_description(self, desc: str) -> None:
        """Change what the bar says is being done (a phase: ``"sweep (compiling)"``)."""
        self.desc = desc
        if self._tqdm is not None:
            self._tqdm.set_description_str(desc or None)

    def restart_clock(self) -> None:
        """Start the clock again before the first item (after a compile phase), so that the
        rate and the time left measure the loop alone."""
        self._start = time.monotonic()
        if self._tqdm is not None:
            self._tqdm.reset(total=self.total)
            self._tqdm.update(self.n)

    def set_postfix(self, **values) -> None:
        """Show ``name=value`` pairs after the counts (floats with 4 significant digits)."""
        self._postfix = ", ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items()
        )
        if self._tqdm is not None:
            self._tqdm.set_postfix_str(self._postfix, refresh=False)

    def write(self, text: str) -> None:
        """Write ``text`` and a newline (a message, not progress: written whatever the mode);
        on a terminal the bar is cleared first and redrawn below it."""
        try:
            if self._tqdm is not None and not self._closed:
                self._tqdm.write(text, file=self.stream)
            else:
                self.stream.write(text + "\n")
            self.stream.flush()
        except (OSError, ValueError):
            pass

    def summary(self) -> str:
        """The one-line account of the loop: ``desc done/total unit in mm:ss (rate unit/s)``."""
        from tqdm import tqdm

        elapsed = time.monotonic() - self._start
        done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        rate = f" ({_rate(self.n / elapsed)} {self.unit}/s)" if elapsed > 0 and self.n else ""
        head = f"{self.desc} " if self.desc else ""
        tail = f", {self._postfix}" if self._postfix else ""
        return f"{head}{done} {self.unit} in {tqdm.format_interval(elapsed)}{rate}{tail}"

    def close(self, *, failed: bool = False) -> None:
        """End the bar (its last state stays on the terminal) or write the summary line.

        With ``failed`` (the loop ended by an exception) no summary line is written. A
        closed or broken stream never stops the work: writing to it is then given up.
        """
        if self._closed:
            return
        self._closed = True
        try:
            if self._tqdm is not None:
                self._tqdm.close()
            elif self.mode == "summary" and not failed:
                self.stream.write(self.summary() + "\n")
                self.stream.flush()
        except (OSError, ValueError):
            pass

    def __enter__(self) -> Bar:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(failed=exc_type is not None)
