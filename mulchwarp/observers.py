"""Observers of the step schedule: each gets every measured row (a :class:`FrameContext`) and does one job.

* :class:`CsvObserver`: ``curve.csv``, flushed row by row (a partial file stays readable);
* :class:`FrameKeeper`: the kept frames, for the pictures;
* :class:`UsdObserver`: the kept frames as USD time samples (saved crash-safely by the writer);
* :class:`ProgressObserver`: a tqdm bar on a terminal, a line every ~10 % with an ETA elsewhere.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np


@dataclasses.dataclass
class FrameContext:
    """One measured row: the state, its measurement, host copies of the frame's data, and the row.

    ``spec`` is the run's :class:`mulchwarp.protocol.ProtocolSpec`, ``state`` its
    :class:`mulchwarp.model.State` (annotations only: this module imports neither).
    """

    spec: ProtocolSpec
    state: State
    measurement: object
    node_pos_m: np.ndarray
    bond_intact: np.ndarray
    elongation: float = 0.0
    clock: float = 0.0  # the loading clock: steps at the spec's speed (a paced run takes fewer)
    row: list = dataclasses.field(default_factory=list)
    regular: bool = False  # a regular output frame (not a dense or tail row)
    stopping: bool = False  # the last row of the run
    time_code: float = 0.0  # USD time code of a regular frame (an integer) or of a tail row
    peak_force_N: float = 0.0  # the largest force of the rows so far, this one included

    @property
    def step(self) -> int:
        return self.measurement.step


@dataclasses.dataclass
class Frame:
    """A kept frame (for pictures): positions, intact mask, bond strains; soil positions and body poses when the model has them."""

    index: int
    time_s: float
    elongation: float
    node_pos_m: np.ndarray
    bond_intact: np.ndarray
    bond_strain: np.ndarray
    label: str = ""
    soil_pos_m: np.ndarray | None = None  # (P, 3) float32
    body_matrix: np.ndarray | None = None  # (B, 4, 4): world x = M @ (body-frame y, 1), y the body's mesh as built
    time_code: float = 0.0  # its USD time code (a resumed run writes its USD again from the kept frames)



def body_matrices(pivots: np.ndarray, rotations: np.ndarray, pivots0: np.ndarray) -> np.ndarray:
    """(B, 4, 4) world transforms of posed bodies: x = p + R (y - p0)."""
    m = np.tile(np.eye(4), (len(pivots), 1, 1))
    m[:, :3, :3] = rotations
    m[:, :3, 3] = pivots - np.einsum("bij,bj->bi", rotations, pivots0)
    return m


class CsvObserver:
    """``curve.csv``: a header, then one row per measurement, flushed row by row (a partial file stays readable).

    ``resume_bytes``: continue a resumed run's file, cut back to its length at the checkpoint (rows
    written after it, or one cut by a kill, are written again by the resumed run). ``bytes`` is the
    length written so far.
    """

    def __init__(self, path: Path, columns, resume_bytes: int | None = None):
        path = Path(path)
        if resume_bytes is None:
            self._fh = open(path, "w", buffering=1)
            self.bytes = 0
            self._write(",".join(columns) + "\n")
            return
        size = path.stat().st_size if path.exists() else 0
        if size < resume_bytes:
            from .errors import InputError

            raise InputError(f"{path} is shorter ({size} bytes) than at the checkpoint ({resume_bytes}); it cannot be continued")
        with open(path, "rb+") as fh:
            fh.truncate(resume_bytes)
        self._fh = open(path, "a", buffering=1)  # noqa: SIM115 - open for the run, closed by close()
        self.bytes = int(resume_bytes)

    def _write(self, line: str) -> None:
        self._fh.write(line)
        self.bytes += len(line.encode())

    def on_row(self, ctx: FrameContext) -> None:
        self._write(",".join(f"{v:.9g}" if isinstance(v, float) else str(v) for v in ctx.row) + "\n")

    def close(self) -> None:
        self._fh.close()


class FrameKeeper:
    """Keeps the kept frames (every ``every``-th regular frame and the last) for the pictures."""

    def __init__(self, solver: Solver, every: int):
        self.solver, self.every, self.frames = solver, every, []
        self._regular = 0

    kept = False  # whether the last row was kept

    def on_row(self, ctx: FrameContext) -> None:
        self.kept = ctx.regular and (self._regular % self.every == 0 or ctx.stopping)
        if not ctx.regular:
            return
        if self.kept:
            model, st = self.solver.model, ctx.state
            soil = st.soil_pos.numpy().astype(np.float32) if model.soil is not None else None
            poses = body_matrices(st.body_pivot.numpy(), st.body_rotation.numpy(), model.bodies.pivot0_np) if model.bodies is not None else None
            self.frames.append(Frame(len(self.frames), ctx.measurement.time_s, ctx.elongation, ctx.node_pos_m.astype(np.float32),
                                     ctx.bond_intact.copy(), self.solver.last_bond_strain(), soil_pos_m=soil, body_matrix=poses,
                                     time_code=ctx.time_code))  # fmt: skip
        self._regular += 1

    def close(self) -> None:
        pass


class UsdObserver:
    """Writes the kept frames to USD (see :mod:`mulchwarp.usd`); the keeper decides which frames."""

    def __init__(self, writer, keeper: FrameKeeper, spec: ProtocolSpec):
        self.writer, self.keeper, self.spec = writer, keeper, spec

    def on_row(self, ctx: FrameContext) -> None:
        if self.keeper.kept:
            self.write(self.keeper.frames[-1], ctx.node_pos_m)

    def write(self, f: Frame, node_pos_m: np.ndarray | None = None) -> None:
        """Author kept frame ``f`` (``node_pos_m``: its positions at full precision; the USD keeps float32, as the frame)."""
        offsets = {n: np.asarray(self.spec.clamp_velocity_m_s[n], float) * f.time_s for n in self.spec.model.clamp_names}
        # the keeper's copies of this frame (soil positions, body poses): one host copy serves the pictures and the USD
        self.writer.write_frame(f.time_s, f.node_pos_m if node_pos_m is None else node_pos_m, f.bond_intact, f.bond_strain, offsets,
                                time_code=f.time_code, body_matrix=f.body_matrix, soil_pos_m=f.soil_pos_m)  # fmt: skip

    def close(self) -> None:
        self.writer.close()


def duration_text(s: float) -> str:
    """A wall time for people: "under a second", "42 s", "12 min", "3.5 h", "4 days"."""
    if s < 1:
        return "under a second"
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    if s < 2 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.0f} days"


class ProgressObserver:
    """Progress: a tqdm bar on a terminal; otherwise a log line every ~10 % of the steps, and at least every
    ``LINE_EVERY_S`` seconds (a 20-minute scene would say nothing for 2 minutes), with an ETA.

    The total is the steps to the maximum elongation until the stop rule fires; from then on
    it is the step where the run will end, so the bar ends at 100 %. Where the protocol expects the run to stop
    sooner (``longest_steps``: the steps to the maximum elongation; the total: to the expected end,
    :func:`mulchwarp.protocol.expected_steps`) the total is the expected end until the run goes past it; then one
    line says so and the total is ``longest_steps``.

    A paced run (``paced``: :class:`mulchwarp.protocol.LoadPacer` loads faster while the film is far from failure)
    takes fewer steps than that total: until the stop rule fires its progress is the loading's, the loading clock
    (``ctx.clock``: steps at the spec's speed) against the total, and its ETA assumes the pace so far; after it,
    the tail's steps take the rest of the way to 100 %.

    ``estimate_s``: the wall time announced before the run [s], or (shortest, longest) for a paced run; once, after
    ``MEASURE_AFTER_S``, a line gives the total the measured rate projects if it is outside that by more than
    ``ESTIMATE_OFF_BY``.
    """

    LINE_EVERY_S = 30.0
    MEASURE_AFTER_S = 10.0  # the pre-run estimate is checked against the measured rate once, this far into the run
    ESTIMATE_OFF_BY = 1.5  # ... and a line says the measured total when the two differ by more than this factor

    def __init__(self, name: str, total_steps: int, terminal: bool, estimate_s: float | tuple | None = None, start_step: int = 0,
                 paced: bool = False, start_clock: float | None = None, longest_steps: int | None = None):  # fmt: skip
        self.name, self.total, self.terminal, self.paced = name, int(total_steps), terminal, bool(paced)
        self.longest = max(self.total, int(longest_steps or 0))  # the total once the run goes past its expected end
        self._stop_fired = False
        self.start = int(start_step)  # a resumed run starts here: its rate counts the steps since
        self.start_clock = float(self.start if start_clock is None else start_clock)
        if estimate_s is not None and not isinstance(estimate_s, tuple):
            estimate_s = (float(estimate_s), float(estimate_s))
        self.estimate_s = estimate_s  # (shortest, longest) wall time announced before the run [s], or None
        self._measured = estimate_s is None
        self._tail = None  # once the stop rule fired (a paced run): (step, percent) at the first row after
        self._tail_pending = False
        self._t0 = time.perf_counter()
        self._last_line = self._t0
        self._timed_last = False  # the last line came on time, not at a 10 % mark
        self._next_pct = 10
        while self._next_pct <= 100.0 * (self.start_clock if self.paced else self.start) / max(self.total, 1):  # a resumed run
            self._next_pct += 10
        self._pct = min(100.0, 100.0 * self.start_clock / max(self.total, 1)) if self.paced else 0.0  # a resumed run's share
        self._bar = None
        if terminal:
            from tqdm import tqdm

            if self.paced:  # in percent of the loading: the steps to come depend on the pace
                self._bar = tqdm(total=100.0, initial=self._pct, desc=name, leave=True,
                                 bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]{postfix}")  # fmt: skip
            else:
                self._bar = tqdm(total=self.total, initial=self.start, unit="step", unit_scale=True, desc=name, leave=True)

    def set_total(self, total_steps: int) -> None:
        """The stop rule fired: the run ends at step ``total_steps``."""
        self.total = max(1, int(total_steps))
        self._stop_fired = True
        if self.paced:  # the next row starts the tail from where the loading's progress is
            self._tail, self._tail_pending = None, True
            return
        if self._bar is not None:
            self._bar.total = self.total
            self._bar.refresh()

    def _progress(self, ctx, elapsed: float) -> tuple:
        """(percent done, ETA [s], the text in brackets) at ``ctx``, ``elapsed`` seconds into the run."""
        step = ctx.step
        if self._tail_pending:
            self._tail, self._tail_pending = (step, self._pct), False
        if self.paced and self._tail is None:  # the loading's share of the way to the maximum elongation, at the pace so far
            clock = float(ctx.clock)
            eta = elapsed * (self.total - clock) / (clock - self.start_clock) if clock > self.start_clock else float("nan")
            return min(100.0 * clock / self.total, 100.0), eta, f"{step:,} steps, the load paced"
        if self.paced:  # the tail: its steps take the rest of the way
            s0, p0 = self._tail
            pct = p0 + (100.0 - p0) * (step - s0) / max(self.total - s0, 1)
        else:
            pct = 100.0 * step / self.total
        eta = elapsed * (self.total - step) / (step - self.start) if step > self.start else float("nan")
        return pct, eta, f"{step:,} of {self.total:,} steps"

    def _past_expected_end(self, ctx) -> None:
        """The run went past the end it was expected to stop by (and its stop rule has not fired): count on to the longest."""
        if self._stop_fired or self.total >= self.longest or (float(ctx.clock) if self.paced else ctx.step) < self.total:
            return
        text = (f"{self.name}: not stopped by step {self.total:,} as expected; it goes on to step {self.longest:,} at the "
                "latest")  # fmt: skip
        self.total = self.longest
        pct = 100.0 * (float(ctx.clock) if self.paced else ctx.step) / self.total  # the share of the longer way
        self._next_pct = 10 * (int(pct // 10) + 1)
        if self.paced:
            self._pct = pct  # the loading's share goes back once, to that of the longer way
        if self._bar is not None:
            if self.paced:
                self._bar.n = pct
            else:
                self._bar.total = self.total
            self._bar.refresh()
            self._bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def on_row(self, ctx: FrameContext) -> None:
        now = time.perf_counter()
        elapsed = now - self._t0
        self._past_expected_end(ctx)
        pct, eta, what = self._progress(ctx, elapsed)
        pct = max(pct, self._pct) if self.paced else pct  # a paced run's share never goes back
        self._pct = pct
        done = ctx.step
        if not self._measured:
            self._check_estimate(ctx, pct, elapsed)
        if self._bar is not None:
            if self.paced:
                self._bar.update(max(0.0, min(pct, 100.0) - self._bar.n))
                self._bar.set_postfix_str(f"{done:,} steps", refresh=False)
            else:
                self._bar.update(max(0, done - self._bar.n))
            return
        on_time = now - self._last_line >= self.LINE_EVERY_S and done > 0
        due = pct >= self._next_pct
        if due and not (on_time or ctx.stopping) and self._timed_last and now - self._last_line < 0.2 * self.LINE_EVERY_S:
            while self._next_pct <= pct:  # a line on time came just before: this 10 % line would repeat it
                self._next_pct += 10
            return
        if due or ctx.stopping or on_time:
            self._timed_last = on_time and not due
            self._last_line = now
            print(f"{self.name}: {min(pct, 100.0):3.0f}% ({what}), {elapsed:.0f} s elapsed, ETA {max(eta, 0.0):.0f} s",
                  file=sys.stderr, flush=True)  # fmt: skip
            while self._next_pct <= pct:
                self._next_pct += 10

    def _check_estimate(self, ctx, pct: float, elapsed: float) -> None:
        """Once, after ``MEASURE_AFTER_S``: the total wall time the measured rate gives, if it is far outside the
        estimate (the estimate adds up per-node and per-particle costs; how many contacts a tool makes, for one, is not in it)."""
        if elapsed < self.MEASURE_AFTER_S or ctx.step <= self.start:
            return
        self._measured = True
        if self.paced:
            start_pct = 100.0 * self.start_clock / self.total
            projected = elapsed * (100.0 - start_pct) / (pct - start_pct) if pct > start_pct else float("inf")
        else:
            projected = elapsed * (self.total - self.start) / (ctx.step - self.start)
        shortest, longest = self.estimate_s
        if not (projected > self.ESTIMATE_OFF_BY * longest or projected * self.ESTIMATE_OFF_BY < shortest):
            return
        # "so far": a scene's rate moves as it evolves (the repose test's full tube steps at half the rate of its heap)
        text = (f"{self.name}: measured {(ctx.step - self.start) / elapsed:,.0f} steps/s: about {duration_text(projected)} in all"
                f" at the {'pace' if self.paced else 'rate'} so far, not the {duration_text(longest)} estimated")  # fmt: skip
        if self._bar is not None:
            self._bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
