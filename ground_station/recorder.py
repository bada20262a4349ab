"""The rerun side of the bridge: what one flush of telemetry and events becomes in the recording.

:class:`FlightRecorder` logs (rerun's global recording stream, opened by
:class:`ground_station.rerun_bridge.RerunBridge`) the static styles of every entity, then per
flush one ``rr.send_columns`` per entity of :data:`ground_station.layout.SERIES`, the 3-D
trajectory, the events as one ``TextLog`` batch and their marks on the plots, and at the end the
summary document (docs/operator.md), also when the bridge is stopped before the flight's end.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from ground_station.derive import INDEX, FlightContext, FlightStats, Trajectory, derive_columns
from ground_station.events import describe, summary_markdown
from ground_station.layout import (
    EVENTS_ENTITY,
    MARKS,
    MODE_COLOURS,
    PALETTE,
    SERIES,
    SUMMARY_ENTITY,
    TRAJECTORY,
    VEHICLE_HALF_SIZE,
    Series,
    marked,
)
from interfaces.arrays import FloatArray
from interfaces.topics import TELEMETRY_STRUCT


def _rgba(names: list[str]) -> Any:
    return np.array([PALETTE[n] for n in names], dtype=np.uint8)


class FlightRecorder:
    """Telemetry payloads and events of one flight into the rerun recording (module docstring).

    Parameters
    ----------
    ctx : FlightContext
        What the controller's configuration gave (limits, control period, switching rule).
    """

    def __init__(self, ctx: FlightContext) -> None:
        self.ctx = ctx
        self.rows = 0
        self.bad_payloads = 0
        self.last_step = -1
        self.last_t_s = 0.0
        available = derive_columns(np.zeros((0, len(INDEX))), ctx).keys()
        self.series: tuple[tuple[str, tuple[Series, ...]], ...] = tuple(
            (entity, tuple(s for s in series if s.column in available)) for entity, series in SERIES)
        self.trajectory = Trajectory(ctx.control_period_s)
        self.stats = FlightStats()
        self.mark_counts: dict[str, int] = {}
        self._pending_marks: list[tuple[str, int, float]] = []
        self._previous: tuple[Any, dict[str, FloatArray]] = (np.zeros(0, dtype=np.int64), {})
        """The last flush's steps and the marked series of every plot (an event may come a flush late)."""
        self._deadline_misses = 0.0

    def log_static(self) -> None:
        """Names, colours and styles of every entity."""
        import rerun as rr

        for entity, series in self.series:
            rr.log(entity, rr.SeriesLines(names=[s.name for s in series], colors=_rgba([s.colour for s in series]),
                                          widths=[s.width for s in series]), static=True)
        for kind, mark in MARKS.items():
            for plot in mark.plots:
                rr.log(f"{plot}/marks/{kind}", rr.SeriesPoints(names=[mark.name], colors=_rgba([mark.colour]),
                                                               markers=[rr.components.MarkerShape[mark.marker]],
                                                               marker_sizes=[5.0]), static=True)
        rr.log(TRAJECTORY, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rr.log(f"{TRAJECTORY}/vehicle", rr.Boxes3D(half_sizes=[VEHICLE_HALF_SIZE], colors=_rgba(["white"]),
                                                    fill_mode="solid"), static=True)

    def log(self, raw: list[bytes], events: deque[dict[str, Any]]) -> int:
        """Log telemetry payloads (one ``send_columns`` per entity), then the events (emptying
        ``events``) and their marks; return the rows logged."""
        size = TELEMETRY_STRUCT.size
        good = [r for r in raw if r and len(r) % size == 0]
        self.bad_payloads += len(raw) - len(good)
        rows = 0
        cols: dict[str, FloatArray] = {}
        steps = np.zeros(0, dtype=np.int64)
        if good:
            table = np.array(list(TELEMETRY_STRUCT.iter_unpack(b"".join(good))), dtype=float)
            cols = derive_columns(table, self.ctx)
            steps = table[:, INDEX["step"]].astype(np.int64)
            self._log_table(table, cols, steps)
            rows = len(table)
        marks = {entity: cols[marked(series).column] for entity, series in self.series} if rows else {}
        self._log_events(events, (steps, marks))
        if rows:
            self._previous = (steps, marks)
        return rows

    def _log_table(self, table: FloatArray, cols: dict[str, FloatArray], steps: Any) -> None:
        import rerun as rr

        t_s = table[:, INDEX["t_s"]]
        times = rr.TimeColumn("sim_time", duration=t_s)
        step_col = rr.TimeColumn("step", sequence=steps)
        for entity, series in self.series:
            values = np.column_stack([cols[s.column] for s in series])
            rr.send_columns(entity, indexes=[times, step_col], columns=rr.Scalars.columns(scalars=values))
        misses = table[:, INDEX["deadline_misses"]]
        missed = np.flatnonzero(np.diff(misses, prepend=self._deadline_misses) > 0)
        self._deadline_misses = float(misses[-1])
        if len(missed):
            self._send_marks("timing/marks/deadline_miss", t_s[missed], steps[missed], cols["cycle_us"][missed])
        self._log_trajectory(t_s, steps, cols, table)
        self.stats.add(t_s, cols, table[:, INDEX["lyapunov"]], self._deadline_misses)
        self.rows += len(table)
        self.last_step = int(steps[-1])
        self.last_t_s = float(t_s[-1])

    def _log_trajectory(self, t_s: FloatArray, steps: Any, cols: dict[str, FloatArray], table: FloatArray) -> None:
        """The path as one segment per kept point (from the previous one), coloured by mode, and the
        vehicle's transform (position, pitched by theta about the view's y axis)."""
        import rerun as rr

        gamma = table[:, INDEX["theta_rad"]] - table[:, INDEX["alpha_rad"]]
        keep, pos = self.trajectory.advance(t_s, steps, cols["V_ftps"], gamma, cols["H_ft"])
        if not len(keep):
            return
        prev = self.trajectory.last_point or tuple(pos[0])
        starts = np.vstack([np.array(prev)[None, :], pos[:-1]])
        self.trajectory.last_point = (float(pos[-1, 0]), float(pos[-1, 1]), float(pos[-1, 2]))
        modes = cols["mode"][keep].astype(np.int64)
        colours = _rgba([MODE_COLOURS[(m - 1) % len(MODE_COLOURS)] for m in modes.tolist()])
        indexes = [rr.TimeColumn("sim_time", duration=t_s[keep]), rr.TimeColumn("step", sequence=steps[keep])]
        rr.send_columns(f"{TRAJECTORY}/path", indexes=indexes,
                        columns=rr.LineStrips3D.columns(strips=np.stack([starts, pos], axis=1), colors=colours,
                                                        radii=np.full(len(keep), -1.5, dtype=np.float32)))
        half = 0.5 * table[keep, INDEX["theta_rad"]]
        quat = np.column_stack([np.zeros(len(keep)), -np.sin(half), np.zeros(len(keep)), np.cos(half)])
        rr.send_columns(f"{TRAJECTORY}/vehicle", indexes=indexes,
                        columns=rr.Transform3D.columns(translation=pos, quaternion=quat))

    def _log_events(self, events: deque[dict[str, Any]], current: tuple[Any, dict[str, FloatArray]]) -> None:
        """The events as one ``TextLog`` batch; their marks where their step has been logged."""
        import rerun as rr

        texts: list[str] = []
        levels: list[str] = []
        times: list[float] = []
        ev_steps: list[int] = []
        while events:
            event = events.popleft()
            described = describe(event)
            if described is None:
                continue
            text, level, mark = described
            t_s = float(event.get("t_s", self.last_t_s))
            step = int(event.get("step", max(self.last_step, 0)))
            texts.append(text)
            levels.append(level)
            times.append(t_s)
            ev_steps.append(step)
            if mark is not None:
                self.mark_counts[mark] = self.mark_counts.get(mark, 0) + 1
                self._pending_marks.append((mark, step, t_s))
        if texts:
            rr.send_columns(EVENTS_ENTITY, indexes=[rr.TimeColumn("sim_time", duration=times),
                                                    rr.TimeColumn("step", sequence=ev_steps)],
                            columns=rr.TextLog.columns(text=texts, level=levels))
        self._resolve_marks(current, final=False)

    def _resolve_marks(self, current: tuple[Any, dict[str, FloatArray]], *, final: bool) -> None:
        """Log the marks whose step has been logged, at the plot's value at that step (this flush or
        the one before), else at the last value logged; at the end, every one left."""
        ready: dict[str, list[tuple[float, int, float]]] = {}
        pending: list[tuple[str, int, float]] = []
        for mark, step, t_s in self._pending_marks:
            if step > self.last_step and not final:
                pending.append((mark, step, t_s))
                continue
            for plot in MARKS[mark].plots:
                value = self._value_at(plot, step, current)
                if value is not None:
                    ready.setdefault(f"{plot}/marks/{mark}", []).append((t_s, step, value))
        self._pending_marks = pending
        for entity, marks in ready.items():
            t, k, v = zip(*marks, strict=True)
            self._send_marks(entity, np.array(t), np.array(k, dtype=np.int64), np.array(v))

    def _value_at(self, plot: str, step: int, current: tuple[Any, dict[str, FloatArray]]) -> float | None:
        """The value a mark at ``step`` sits on in ``plot`` (None before anything was logged)."""
        for steps, values in (current, self._previous):
            if len(steps) and steps[0] <= step <= steps[-1]:
                return float(values[plot][int(np.searchsorted(steps, step))])
        steps, values = self._previous
        return float(values[plot][-1]) if len(steps) else None

    @staticmethod
    def _send_marks(entity: str, t_s: Any, steps: Any, values: Any) -> None:
        import rerun as rr

        indexes = [rr.TimeColumn("sim_time", duration=t_s), rr.TimeColumn("step", sequence=steps)]
        rr.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values))

    def finish(self, flight_end: dict[str, Any] | None, stop_signal: str = "") -> None:
        """The marks still pending and the summary document: of the controller's ``flight_end`` event when it
        came, else (the bridge stopped first, by ``stop_signal``) of the steps logged so far, its reason saying
        so; at the last step logged."""
        import rerun as rr

        self._resolve_marks((np.zeros(0, dtype=np.int64), {}), final=True)
        end = flight_end if flight_end is not None else {
            "reason": f"recording stopped by {stop_signal or 'the bridge'} before the flight's end", "steps": self.rows}
        rr.set_time("sim_time", duration=self.last_t_s)
        rr.set_time("step", sequence=max(self.last_step, 0))
        rr.log(SUMMARY_ENTITY, rr.TextDocument(summary_markdown(end, self.stats, self.ctx, self.mark_counts),
                                               media_type="text/markdown"))
