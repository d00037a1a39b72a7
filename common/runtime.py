"""The small runtime every service shares: options, session lifetime, liveliness, shutdown, logging.

A service module provides ``start(session, keys, args, log)``: it declares its subscribers and
queryables and returns an object with ``close()`` (or None). :func:`run_service` does the rest::

    def main(argv=None):
        args = service_parser("grounding", "CSL grounding", state=True).parse_args(argv)
        return run_service("grounding", args, start)

The liveliness token ``services/<name>`` is declared only after ``start`` returned, so a launcher
or a test that sees the token knows the service is ready to take messages.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import warnings
from collections.abc import Callable
from typing import Any, Protocol

import zenoh

from common.keys import Keys
from common.log_text import EscapingFilter
from common.zenoh_config import DEFAULT_ENDPOINT, build_config


class Closeable(Protocol):
    def close(self) -> None: ...


StartFn = Callable[[zenoh.Session, Keys, argparse.Namespace, logging.Logger], "Closeable | None"]


def add_connection_arguments(parser: argparse.ArgumentParser, default_mode: str = "client") -> None:
    """The contract's connection options, shared by services and client commands."""
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT} when nothing is given)")
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on (repeatable; default none)")
    parser.add_argument("--mode", choices=("peer", "client"), default=default_mode,
                        help=f"Zenoh session mode (default {default_mode})")
    parser.add_argument("--namespace", default=None, metavar="NS",
                        help="key prefix, e.g. hsr1 -> hsr1/robot/cloud (default none)")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE",
                        help="JSON5 Zenoh configuration to start from (TLS, credentials, ...)")


def session_config(args: argparse.Namespace) -> zenoh.Config:
    """The Zenoh config of ``args``; connects to the default loopback router when nothing is named."""
    connect = args.connect or ([] if (args.listen or args.zenoh_config) else [DEFAULT_ENDPOINT])
    return build_config(args.mode, listen=args.listen or (), connect=connect, config_file=args.zenoh_config)


def service_parser(name: str, description: str, state: bool = False) -> argparse.ArgumentParser:
    """An argument parser with the options every service takes (see the contract)."""
    parser = argparse.ArgumentParser(prog=f"python -m services.{name}", description=description)
    add_connection_arguments(parser)
    if state:
        parser.add_argument("--state-dir", default=f"state/{name}", metavar="DIR",
                            help=f"where state survives restarts (default state/{name})")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return parser


def configure_logging(name: str, level: str = "INFO") -> logging.Logger:
    """One line per event on stderr, prefixed with the service name.

    Text from the wire in a record's arguments is escaped and truncated (:mod:`common.log_text`);
    Python warnings (numpy's RuntimeWarnings among them) become one warning line each, naming
    where they arose, instead of raw text on stderr.
    """
    logging.basicConfig(level=getattr(logging, level), stream=sys.stderr,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, EscapingFilter) for f in handler.filters):
            handler.addFilter(EscapingFilter())
    log = logging.getLogger(f"groundling.{name}")
    warnings.showwarning = lambda message, category, filename, lineno, file=None, line=None: log.warning(
        "%s in %s:%d: %s", category.__name__, filename, lineno, message)
    return log


def run_service(name: str, args: argparse.Namespace, start: StartFn) -> int:
    """Run a service until SIGINT or SIGTERM; returns the process exit code (0 on a clean stop)."""
    log = configure_logging(name, getattr(args, "log_level", "INFO"))
    stop = threading.Event()

    def _on_signal(signum: int, _frame: Any) -> None:
        log.info("received %s, shutting down", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    keys = Keys(args.namespace)
    try:
        conf = session_config(args)
    except Exception as exc:  # a bad endpoint or config file: say so and exit non-zero
        log.error("invalid Zenoh configuration: %s", exc)
        return 2
    with zenoh.open(conf) as session:
        node = start(session, keys, args, log)
        token = session.liveliness().declare_token(keys.service(name))
        log.info("ready as %s (zid %s)", keys.service(name), session.zid())
        try:
            while not stop.wait(0.2):
                pass
        finally:
            token.undeclare()
            if node is not None:
                node.close()
    log.info("stopped")
    return 0
