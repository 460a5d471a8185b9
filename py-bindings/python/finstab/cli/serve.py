"""``serve [--address HOST:PORT] [--token-file FILE] [limits ...]``: an environment server
(dm_env_rpc on gRPC, loopback by default) whose worlds learners in other processes,
machines and languages step (see ``finstab.server`` and the manual's *Serving
environments*).
"""

from __future__ import annotations

import argparse
import sys

from finstab._args import bounded_int, finite_float
from finstab.server import server_settings

NAME = "serve"
HELP = "serve environments over the network (dm_env_rpc on gRPC)"


def add_arguments(q: argparse.ArgumentParser) -> None:
    """The flags of ``serve``."""
    count = bounded_int(0, 2**63)  # the server checks each setting's own range, naming its flag
    for setting in server_settings():  # one flag per field of the Rust ServerConfig
        kind = {"integer": count, "number": finite_float}.get(setting["kind"], str)
        q.add_argument(setting["flag"], dest=setting["path"], type=kind, default=None, help=setting["help"])


def run(args: argparse.Namespace, q: argparse.ArgumentParser) -> int:
    """Checks the arguments of ``serve`` (a usage error on ``q``, naming the flag) and runs it."""
    from finstab.server import serve

    keys = [setting["path"] for setting in server_settings()]
    try:
        return serve(**{k: getattr(args, k) for k in keys})
    except (ValueError, OSError) as e:  # the server's own checks: one line naming the flag or file
        print(f"finstab serve: {e}", file=sys.stderr)
        return 2
