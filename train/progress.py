"""Progress of a training run, and a clean stop on Ctrl-C.

``RunProgress`` is an SB3 callback that shows the steps done of the whole run (a resumed run
counts from its checkpoint's steps, not from zero), the rate and an ETA.  The clock starts at
the end of the first step, so that the compilation of the numba kernels on that step does not
enter the rate; the ETA shows once the rate has been measured over a few seconds.  On a
terminal the line is rewritten in place; elsewhere (a pipe, a log file) a plain line is
printed every ``every_s`` seconds.

``interruptible`` turns a Ctrl-C (SIGINT) during training into one line and a
``KeyboardInterrupt`` the caller catches, so that it saves the model as a finished run does.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import time

from stable_baselines3.common.callbacks import BaseCallback

#: seconds of measured rate before an ETA is shown
STEADY_S = 3.0


def format_duration(seconds: float) -> str:
    """``seconds`` as ``h:mm:ss`` (or ``m:ss`` under an hour)."""
    s = int(round(seconds))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def progress_line(done: int, total: int, rate: float | None, unit: str = "steps") -> str:
    """One line: ``done/total (percent)``, the rate (per second) and the ETA, or that the rate
    is still being measured (``rate is None``)."""
    pct = 100.0 * done / max(total, 1)
    head = f"{done:,}/{total:,} {unit} ({pct:3.0f} %)"
    if rate is None:
        return f"{head}  measuring the rate ..."
    eta = format_duration(max(total - done, 0) / max(rate, 1e-9))
    return f"{head}  {rate:,.0f} {unit}/s  ETA {eta}"


def run_end(done: int, total: int, rollout: int) -> int:
    """Where SB3 ends a run asked for ``total`` steps with ``done`` already done: at the first
    whole rollout (``rollout`` steps: ``n_steps × n_envs``) at or past ``total``."""
    left = max(total - done, 0)
    return done + -(-left // rollout) * rollout


class RunProgress(BaseCallback):
    """The progress of a run of ``total`` steps (see the module docstring).

    total: the run's steps (``total_timesteps``); every_s: seconds between plain lines when
    the stream is not a terminal; stream: where to write (default ``sys.stdout``).
    """

    def __init__(self, total: int, unit: str = "steps", every_s: float = 10.0, stream=None):
        super().__init__()
        self.total, self.unit, self.every_s = int(total), unit, float(every_s)
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.clock = None  # (time, steps) at the end of the first step
        self.last_print = 0.0

    def rate(self, now: float, final: bool = False) -> float | None:
        """Steps per second since the first step, once measured for ``STEADY_S`` seconds
        (at the end of the run, whatever was measured)."""
        if self.clock is None or now - self.clock[0] < (1e-3 if final else STEADY_S):
            return None
        return (self.num_timesteps - self.clock[1]) / (now - self.clock[0])

    def show(self, now: float, final: bool = False) -> None:
        line = progress_line(self.num_timesteps, self.total, self.rate(now, final), self.unit)
        if self.tty:
            self.stream.write("\r" + line + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.last_print = now

    def _on_training_start(self) -> None:
        rollout = getattr(self.model, "n_steps", 1) * self.model.n_envs
        ends = run_end(self.num_timesteps, self.total, rollout)
        if ends != self.total:
            self.stream.write(
                f"{self.total:,} {self.unit} rounded up to whole rollouts of {rollout:,}: "
                f"{ends:,}\n"
            )
            self.total = ends
        self.stream.write(
            f"training: {self.num_timesteps:,} of {self.total:,} {self.unit} done; "
            "the first step compiles the kernels\n"
        )
        self.stream.flush()

    def _on_step(self) -> bool:
        now = time.monotonic()
        if self.clock is None:
            self.clock = (now, self.num_timesteps)
            self.show(now)
        elif now - self.last_print >= (0.5 if self.tty else self.every_s):
            self.show(now)
        return True

    def _on_training_end(self) -> None:
        self.show(time.monotonic(), final=True)


@contextlib.contextmanager
def interruptible():
    """Within the block, the first Ctrl-C (SIGINT) prints one line and raises
    ``KeyboardInterrupt``; any later one is ignored until the block ends.  The caller trains
    inside a ``try`` in the block, catches the ``KeyboardInterrupt`` and saves, in the block:
    a second Ctrl-C cannot cut the saving short."""
    previous = signal.getsignal(signal.SIGINT)

    def stop(signum, frame):
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # saving must not be cut short
        print("\ninterrupted (Ctrl-C): stopping and saving the model ...", flush=True)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
