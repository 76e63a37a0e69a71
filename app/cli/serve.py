"""``cockpit serve``: the web cockpit (REST API, browser page, 3D scene); ``--headless``: REST only."""

from __future__ import annotations

import argparse
from pathlib import Path


def cmd_serve(args: argparse.Namespace) -> int:
    import os

    from ..routes.page import start_warmup
    from ..server import Settings, run

    token = args.token or os.environ.get("COCKPIT_TOKEN")
    data_dir = Path(args.data_dir) if args.data_dir else Settings().data_dir
    hosts = [*args.allowed_host, *filter(None, os.environ.get("COCKPIT_ALLOWED_HOSTS", "").split(","))]
    start_warmup()  # the solver's kernels compiled or loaded in the background; the page says "preparing"
    run(Settings(data_dir=data_dir, host=args.host, port=args.port, token=token, headless=args.headless,
                 viser_port=args.viser_port, allowed_hosts=tuple(h.strip() for h in hosts), cell=args.cell))
    # (create_app refuses a non-loopback host without a token: context.check_binding)
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = sub.add_parser("serve", help="the web cockpit: REST API, browser page and 3D scene")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (anything but loopback needs a token)")
    s.add_argument("--port", type=int, default=8000, help="port of the page and the REST API")
    s.add_argument("--viser-port", type=int, default=8080, help="port of the 3D scene")
    s.add_argument("--headless", action="store_true", help="REST only: no 3D scene")
    s.add_argument("--data-dir", help="where the SQLite store lives (default ~/.local/share/cockpit or "
                                      "$COCKPIT_DATA_DIR)")
    s.add_argument("--token", help="API token (or $COCKPIT_TOKEN); required off loopback")
    s.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                   help="a further name the server answers to in the Host header (repeatable; or $COCKPIT_ALLOWED_HOSTS, "
                        "comma-separated); loopback names and --host always")
    s.add_argument("--cell", default="simulated", metavar="NAME[:CONFIG]",
                   help="the cell the measure step drives: simulated[:SEED] (default), file-exchange:CELL.toml (the "
                        "pose out to a folder, the tracker's export in), or an installed plugin's (entry point group "
                        "cockpit.cells)")
    s.set_defaults(func=cmd_serve)
