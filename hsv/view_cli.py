"""``hsv view RUN``: a finished run's recording in the rerun viewer, native or on the web (``--web``).

The viewer is the rerun binary (:class:`ground_station.viewer.RerunViewer`), a child of this process
that ends with it; ``--web`` serves the page and its gRPC server on 127.0.0.1 unless ``--web-bind``
says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any

from interfaces.cli_text import add_command
from interfaces.errors import UsageError
from interfaces.topics import DEFAULT_VIEWER_GRPC_PORT, DEFAULT_VIEWER_WEB_PORT


def recording_of(run: str) -> Path:
    """The ``.rrd`` of ``RUN``: a run directory's ``recording.rrd``, or the file itself."""
    path = Path(run)
    rrd = path / "recording.rrd" if path.is_dir() else path
    if not rrd.is_file():
        where = f"{path} has no recording.rrd" if path.is_dir() else f"no such recording: {path}"
        raise UsageError(f"{where} (give a run directory, runs/<id>, or an .rrd file)")
    return rrd


def cmd_view(args: argparse.Namespace) -> int:
    """``hsv view``: open the recording; serve until Ctrl-C/SIGTERM (web) or until the window is closed.

    Open runs/<id>/recording.rrd (or an .rrd file) in the native rerun viewer, or serve it to a browser
    with --web until Ctrl-C.
    """
    from ground_station.viewer import RerunViewer, check_port_free, exposure_warning

    rrd = recording_of(args.run)
    if args.web:
        check_port_free(args.web_bind, args.grpc_port, "--grpc-port")
        check_port_free(args.web_bind, args.web_port, "--web-port")
        if warning := exposure_warning(args.web_bind, "--web-bind"):
            print(f"hsv view: {warning}", file=sys.stderr)
    elif not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UsageError("no display for the native viewer ($DISPLAY and $WAYLAND_DISPLAY unset): use --web")

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    # SIGTERM too stops the viewer; SIGINT explicitly (a shell starts background jobs with it ignored)
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    if args.web:
        viewer = RerunViewer.web(bind=args.web_bind, grpc_port=args.grpc_port, web_port=args.web_port, log=None,
                                 rrd=rrd)
    else:
        viewer = RerunViewer.native(bind=args.web_bind, grpc_port=args.grpc_port, log=None, rrd=rrd)
    try:
        viewer.wait_ready()
        ready: dict[str, Any] = {"event": "ready", "rrd": str(rrd), "viewer_url": viewer.url}
        if args.json:
            print(json.dumps(ready, sort_keys=True), flush=True)
        elif viewer.url is not None:
            print(f"hsv view: {rrd} at {viewer.url} (Ctrl-C stops)", flush=True)
        status = viewer.proc.wait()
    except KeyboardInterrupt:
        return 0
    except RuntimeError as exc:
        print(f"hsv view: {exc}", file=sys.stderr)
        return 1
    finally:
        viewer.stop()
    if status != 0:
        print(f"hsv view: the viewer exited with status {status}: {viewer.tail()}", file=sys.stderr)
        return 1
    return 0


def register(sub: Any) -> None:
    """Add ``view`` to the top-level subparsers."""
    p = add_command(sub, "view", cmd_view, help="open a finished run's recording in the rerun viewer (native or --web)")
    p.add_argument("run", metavar="RUN", help="a run directory (runs/<id>) or an .rrd file")
    p.add_argument("--web", action="store_true", help="serve the web viewer instead of opening a window")
    p.add_argument("--web-bind", default="127.0.0.1", metavar="ADDR",
                   help="address of the viewer's servers (default 127.0.0.1; another one is warned about)")
    p.add_argument("--web-port", type=int, default=DEFAULT_VIEWER_WEB_PORT,
                   help=f"the web viewer's HTTP port (default {DEFAULT_VIEWER_WEB_PORT})")
    p.add_argument("--grpc-port", type=int, default=DEFAULT_VIEWER_GRPC_PORT,
                   help=f"the gRPC port the page loads from (default {DEFAULT_VIEWER_GRPC_PORT})")
    p.add_argument("--json", action="store_true", help="print a ready line (JSON: viewer_url, rrd) when serving")
