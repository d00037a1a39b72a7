"""The small runtime every service shares: options, session lifetime, liveliness, shutdown, logging,
and the one worker thread a node hands its messages to.

A service module provides ``start(session, keys, args, log)``: it declares its subscribers and
queryables and returns an object with ``close()`` (or None). :func:`run_service` does the rest::

    def main(argv=None):
        args = service_parser("grounding", "CSL grounding", state=True).parse_args(argv)
        return run_service("grounding", args, start)

The liveliness token ``services/<name>`` is declared only after ``start`` returned, so a launcher
or a test that sees the token knows the service is ready to take messages.

A node's Zenoh callbacks only decode and :meth:`Worker.put`; one :class:`Worker` thread owns the
node's state and handles the items in arrival order, so a slow frame or a slow disk never stalls
Zenoh's receive threads and the state needs no lock. Every process that runs until it is told to
stop (services, the router, the launcher, the demo, the simulated robot) gets its stop event from
:func:`stop_on_signals` and waits on it with :func:`wait_for_stop`.
"""

from __future__ import annotations

import argparse
import collections
import logging
import os
import signal
import sys
import threading
import time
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


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's defaults formatter, every parser's: an option's help ends with its default.

    A default of None, False or an empty list says nothing (an option not given, a flag not
    set), so it is not shown; where None means something the help says what.
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or action.default == []:
            return action.help
        return super()._get_help_string(action)


def add_connection_arguments(parser: argparse.ArgumentParser, default_mode: str = "client") -> None:
    """The contract's connection options, shared by services and client commands."""
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help=f"Zenoh endpoint to connect to (repeatable; {DEFAULT_ENDPOINT} when neither this, --listen "
                             "nor --zenoh-config is given)")
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on (repeatable)")
    parser.add_argument("--mode", choices=("peer", "client"), default=default_mode,
                        help="Zenoh session mode")
    parser.add_argument("--namespace", default=None, metavar="NS",
                        help="key prefix, e.g. hsr1 -> hsr1/robot/cloud")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE",
                        help="JSON5 Zenoh configuration to start from (TLS, credentials, ...)")


def session_config(args: argparse.Namespace) -> zenoh.Config:
    """The Zenoh config of ``args``; connects to the default loopback router when nothing is named."""
    connect = args.connect or ([] if (args.listen or args.zenoh_config) else [DEFAULT_ENDPOINT])
    return build_config(args.mode, listen=args.listen or (), connect=connect, config_file=args.zenoh_config)


def service_parser(name: str, description: str, state: bool = False) -> argparse.ArgumentParser:
    """An argument parser with the options every service takes (see the contract)."""
    parser = argparse.ArgumentParser(prog=f"python -m services.{name}", description=description,
                                     formatter_class=HelpFormatter)
    add_connection_arguments(parser)
    if state:
        parser.add_argument("--state-dir", default=f"state/{name}", metavar="DIR",
                            help="where state survives restarts")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="least severe log lines written")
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
    stop = stop_on_signals(log)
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
            wait_for_stop(stop)
        finally:
            token.undeclare()
            if node is not None:
                node.close()
    log.info("stopped")
    return 0


# -- stopping on a signal ----------------------------------------------------------------------

def stop_on_signals(log: logging.Logger | None = None, exit_after: float | None = None) -> threading.Event:
    """An event that SIGINT and SIGTERM set: the process's one way to be told to stop.

    Parameters
    ----------
    log : logging.Logger, optional
        Logs the signal received.
    exit_after : float, optional
        Seconds the process may take to stop once signalled; past them, or at a second signal, it
        ends at once with exit code 1 (``os._exit``). For a process that nobody may be left to
        SIGKILL when its stop hangs (the router, whose launcher may have died).

    Returns
    -------
    threading.Event
        Set at the first signal. Python lets only the main thread install handlers; called from
        another thread (a test running ``main``), the event is returned without handlers and the
        caller sets it itself.
    """
    stop = threading.Event()

    def _on_signal(signum: int, _frame: Any) -> None:
        if stop.is_set() and exit_after is not None:
            os._exit(1)  # asked twice: the first stop is stuck, leave now
        if log is not None:
            log.info("received %s, shutting down", signal.Signals(signum).name)
        stop.set()
        if exit_after is not None:
            watchdog = threading.Timer(exit_after, lambda: os._exit(1))
            watchdog.daemon = True  # a clean stop is not held up by it
            watchdog.start()

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _on_signal)
    return stop


def wait_for_stop(stop: threading.Event, interval: float = 0.2) -> None:
    """Block until ``stop`` is set.

    The wait is timed: a signal may land on one of Zenoh's threads, and Python runs its handler only
    when the main thread next runs bytecode, so an untimed wait would never return.
    """
    while not stop.wait(interval):
        pass


# -- the worker thread ---------------------------------------------------------------------------

class Worker:
    """One thread that owns a queue and handles its items one at a time, in the order they were put.

    Parameters
    ----------
    name : str
        The thread's name, and the name in log lines.
    handle : callable
        ``handle(item)``, run on the worker thread for each item. The worker keeps no reference to
        the item while ``handle`` runs, so ``handle`` can free a large one (``del``) as soon as it
        is done with it.
    log : logging.Logger
        An exception raised by ``handle`` or ``on_idle`` is logged here with its traceback and the
        worker goes on with the next item: one bad message never stops a node.
    maxsize : int
        Items waiting at most; 0 is no bound.
    max_bytes : int, optional
        Bytes the waiting items may hold at most (``len(item)`` each; items are then ``bytes``).
    overflow : {"refuse", "drop_oldest"}
        What :meth:`put` does when an item does not fit. ``"refuse"``: the new item is not queued
        and ``put`` returns False (the caller logs it). ``"drop_oldest"``: the oldest waiting items
        are dropped until it fits, each passed to ``on_drop``, and the new item is always queued
        (latest wins: a source faster than the worker keeps the worker on its newest items).
    timeout : float or callable, optional
        Seconds the worker waits for an item before it calls ``on_idle``; a callable returning
        seconds or None is asked before every wait, for a deadline that moves (a join's oldest
        half). None (or a callable returning None) waits for an item however long it takes.
    on_idle : callable, optional
        ``on_idle()``, run on the worker thread when ``timeout`` passed with no item: periodic
        expiry, a deadline that came.
    on_drop : callable, optional
        ``on_drop(item)`` for each item ``"drop_oldest"`` dropped (called while ``put`` holds the
        queue's lock: log, count, nothing slow).

    Notes
    -----
    Stopping is :meth:`close`: with ``drain=True`` every item put before it is handled first; with
    ``drain=False`` the item in progress is finished and the waiting ones are dropped. Either way
    ``put`` refuses items from then on.

    A loop that waits for items and for a deadline, such as a join that expires half-situations::

        worker = Worker("join", handle=receive, log=log,
                        timeout=lambda: None if join.next_deadline() is None
                        else max(0.0, join.next_deadline() - time.monotonic()),
                        on_idle=expire_due)
    """

    def __init__(self, name: str, handle: Callable[[Any], None], log: logging.Logger, *, maxsize: int = 0,
                 max_bytes: int | None = None, overflow: str = "refuse",
                 timeout: float | Callable[[], float | None] | None = None,
                 on_idle: Callable[[], None] | None = None, on_drop: Callable[[Any], None] | None = None):
        if overflow not in ("refuse", "drop_oldest"):
            raise ValueError(f"overflow must be 'refuse' or 'drop_oldest', not {overflow!r}")
        self.name, self._handle, self._log = name, handle, log
        self.maxsize, self.max_bytes, self.overflow = max(0, int(maxsize)), max_bytes, overflow
        self._timeout, self._on_idle, self._on_drop = timeout, on_idle, on_drop
        self._items: collections.deque = collections.deque()
        self.queued_bytes = 0
        #: Items dropped: by ``"drop_oldest"``, and those waiting at a ``close(drain=False)``.
        self.dropped = 0
        self._cond = threading.Condition()
        self._stopping = False
        self._drain = True
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def __len__(self) -> int:
        return len(self._items)

    def _fits(self, size: int) -> bool:
        return ((not self.maxsize or len(self._items) < self.maxsize)
                and (self.max_bytes is None or self.queued_bytes + size <= self.max_bytes))

    def put(self, item: Any) -> bool:
        """Queue ``item`` for the worker; False when it was refused (full, or the worker is stopping)."""
        size = len(item) if self.max_bytes is not None else 0
        with self._cond:
            if self._stopping:
                return False
            if not self._fits(size):
                if self.overflow == "refuse":
                    return False
                while self._items and not self._fits(size):
                    old = self._items.popleft()
                    self.queued_bytes -= len(old) if self.max_bytes is not None else 0
                    self.dropped += 1
                    if self._on_drop is not None:
                        self._on_drop(old)
            self._items.append(item)
            self.queued_bytes += size
            self._cond.notify()
        return True

    def _wait_seconds(self) -> float | None:
        return self._timeout() if callable(self._timeout) else self._timeout

    def _take(self) -> list | None:
        """``[item]``, ``[]`` when the timeout passed with none, None when the worker is to stop."""
        with self._cond:
            wait = None if self._stopping else self._wait_seconds()
            deadline = None if wait is None else time.monotonic() + wait
            while not self._items and not self._stopping:
                if deadline is None:
                    self._cond.wait()
                elif (left := deadline - time.monotonic()) <= 0:
                    return []
                else:
                    self._cond.wait(left)
            if not self._items or (self._stopping and not self._drain):
                return None
            item = self._items.popleft()
            self.queued_bytes -= len(item) if self.max_bytes is not None else 0
            return [item]

    def _run(self) -> None:
        while (box := self._take()) is not None:
            try:
                if box:
                    self._handle(box.pop())  # box.pop(): no reference to the item left here
                elif self._on_idle is not None:
                    self._on_idle()
            except Exception:  # one bad item must not stop the node
                self._log.exception("%s: failed", self.name)

    def close(self, drain: bool = True, timeout: float = 10.0) -> bool:
        """Stop the worker (see Notes) and wait up to ``timeout`` s; True when the thread ended."""
        with self._cond:
            self._stopping, self._drain = True, drain
            if not drain:
                self.dropped += len(self._items)
                self._items.clear()
                self.queued_bytes = 0
            self._cond.notify()
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def is_alive(self) -> bool:
        """True while the thread runs (a ``close`` that timed out leaves it running its last item)."""
        return self._thread.is_alive()
