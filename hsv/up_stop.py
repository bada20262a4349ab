"""How ``hsv up`` ends a flight early: SIGINT or SIGTERM, or a failing child (:mod:`hsv.orchestrator`, "Stopping").

The plant is stopped first, the others are waited for in the order the flight's end reaches them, and
what they reported is written (:func:`hsv.up_summary.partial_summary`); the run directory is named.
"""

from __future__ import annotations

import contextlib
import sys
import time
from typing import Any

from hsv.children import ChildFailed
from hsv.up_summary import partial_summary


def wind_down(flight: Any, *, signal_name: str = "", error: str = "") -> dict[str, Any]:
    """After a signal (``signal_name``) or a child's failure (``error``): stop the children of ``flight`` (the
    orchestrator's ``_Flight``) in order, write
    ``flight_log.csv`` and ``summary.json`` from what they reported, name the run directory (module
    docstring, "Stopping"); a second signal meanwhile stops them at once."""
    flight.interrupted = not error
    what = f"{signal_name}: ending the flight" if signal_name else "a process failed: stopping the others"
    print(f"hsv up: {what}, writing what was flown (Ctrl-C again: at once)", file=sys.stderr, flush=True)
    try:
        _stop_in_order(flight)
    except KeyboardInterrupt:
        print("hsv up: stopping at once", file=sys.stderr, flush=True)
        flight.stop_all(timeout_s=2.0)
        for child in flight.children:  # what those that ended in time said (their output is read to the end)
            if child.name not in flight.done and (summary := child.wait_done(2.0)) is not None:
                flight.done[child.name] = summary
    summary = partial_summary(flight, time.monotonic() - flight.t_wall0, signal_name=signal_name, error=error)
    kept = [n for n in ("flight_log.csv", "summary.json", "recording.rrd") if (flight.run_dir / n).exists()]
    print(f"hsv up: {'interrupted by ' + signal_name if signal_name else 'failed'} at t = "
          f"{summary.get('duration_s') or 0.0:.2f} s after {summary.get('steps') or 0} steps; "
          f"{', '.join(kept)} in {flight.run_dir}", file=sys.stderr, flush=True)
    flight.run_dir_named = True
    return summary


def _stop_in_order(flight: Any) -> None:
    """The plant first (SIGINT: its flight ends at a step's boundary); then each other child's ``done``, by
    itself once the flight flew (the controller ends on the plant's close, the relay and the bridge on the
    controller's end), else asked with SIGINT."""
    by_name = {c.name: c for c in flight.children}
    for name in ("plant", "fc", "relay", "bridge"):
        child = by_name.get(name)
        if child is None:
            continue
        # no flight's end will reach it (a serial line carries no close: the controller would wait for its timeout)
        if (name == "plant" or not flight.flying or (name != "fc" and "fc" not in flight.done)
                or (name == "fc" and flight.o.plant_link == "serial")):
            child.signal()
        if name not in flight.done:
            summary = child.wait_done(flight.o.ready_timeout_s)
            if summary is None and child.proc.poll() is None:
                child.signal()
                summary = child.wait_done(flight.o.ready_timeout_s)
            if summary is not None:
                flight.done[name] = summary
        if name == "fc" and flight.link is not None:
            flight.link.close()  # not before: the controller would count a lost ground station
            flight.link = None
        if name == "bridge":
            child.signal()  # a viewer of ours would serve on (the flight is over)
        child.stop(grace_s=flight.o.ready_timeout_s)
    with contextlib.suppress(ChildFailed):
        flight.serial_bytes = flight._stop_serial_pair()
