"""``python -m deploy.router``: a Zenoh router as its own process (pip has no ``zenohd``).

A Python session in router mode routes like ``zenohd`` does (the same Rust core); it reads an
ordinary Zenoh JSON5 configuration. Once it listens it declares the liveliness token
``services/router/<name>`` so that a launcher knows it is up, and it exits 0 on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import sys

import zenoh

from common.runtime import HelpFormatter, configure_logging, stop_on_signals, wait_for_stop
from common.zenoh_config import build_config


#: Seconds a stopping router may take to close its session before it exits regardless.
CLOSE_TIMEOUT = 10.0


def router_token(name: str) -> str:
    """Liveliness key a router named ``name`` declares (outside any robot's namespace)."""
    return f"services/router/{name}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.router", description=__doc__.splitlines()[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="JSON5 Zenoh configuration of the router")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; replaces the file's; tcp/127.0.0.1:7447 when there is no file)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="another router to link to (repeatable; replaces the file's)")
    p.add_argument("--name", default="main", help="name in the liveliness token services/router/NAME")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                   help="least severe log lines written")
    args = p.parse_args(argv)
    log = configure_logging(f"router[{args.name}]", args.log_level)
    # Nobody may be left to SIGKILL a stuck router (its launcher died): it ends itself.
    stop = stop_on_signals(log, exit_after=CLOSE_TIMEOUT)
    listen = args.listen or ([] if args.zenoh_config else ["tcp/127.0.0.1:7447"])
    try:
        conf = build_config("router", listen=listen, connect=args.connect or (), config_file=args.zenoh_config)
        session = zenoh.open(conf)
    except Exception as exc:  # a port in use, a bad certificate path: say which and exit non-zero
        log.error("cannot start the router: %s", exc)
        return 2
    with session:
        token = session.liveliness().declare_token(router_token(args.name))
        log.info("routing (zid %s), listening on %s", session.zid(),
                 conf.get_json("listen/endpoints"))
        wait_for_stop(stop)
        token.undeclare()
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
