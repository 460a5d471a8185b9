"""finstab as an environment server: ``python -m finstab serve`` (or :func:`serve`) runs the
Rust server of the ``finstab-server`` crate inside this process — dm_env_rpc v1 on gRPC, each
world one Rust batch, no Python on the serving path — and :class:`Server` starts one for a
program or a test.

Clients: finstab's own front ends (``FinStabVectorEnv(..., address="HOST:PORT")``,
``FinStabEnv(..., address=...)``, ``finstab.sb3.FinStabVecEnv(..., address=...)``), or any
dm_env_rpc client (the ``dm-env-rpc`` package's ``connection`` and ``dm_env_adaptor``: ``pip
install 'finstab[remote]'``), in any language with gRPC.
"""

from __future__ import annotations

import json
import signal
import sys
from types import FrameType
from typing import Any

from finstab import _core
from finstab._core import Server

__all__ = ["Server", "serve", "server_settings"]


def server_settings() -> list[dict[str, Any]]:
    """Every setting of the server as the Rust ``ServerConfig`` declares it (the test hooks
    aside): ``path`` (the keyword), ``flag`` (``--max-envs``), ``help``, ``kind``
    (``integer``, ``number``, ``string``), ``unit``, ``valid`` (the range's text or None) and
    ``default``. ``python -m finstab serve`` makes its flags from it."""
    return [s for s in json.loads(_core.server_settings_json()) if not s["hidden"]]


def _terminate(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def serve(**settings: Any) -> int:
    """Starts a server with ``settings`` (the fields of the Rust ``ServerConfig``, listed by
    :func:`server_settings`; None = the default), prints ``listening on HOST:PORT`` as the
    first line on stdout, and serves until Ctrl-C or SIGTERM, which shut it down gracefully
    (exit code 0)."""
    server = Server(**{k: v for k, v in settings.items() if v is not None})
    print(f"listening on {server.address}", flush=True)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        server.shutdown()
    print("stopped", file=sys.stderr, flush=True)
    return 0
