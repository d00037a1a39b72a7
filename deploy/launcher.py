"""``groundling up``: a router and the services of one host, each its own process, kept alive.

:class:`Stack` is the Python API (the demo and the tests use it)::

    with Stack("one-host", listen=["tcp/127.0.0.1:7447"]) as stack:
        ...  # stack.endpoint, stack.client_config(), stack.kill("clustering"), stack.restarts

The router runs as ``python -m deploy.router`` and each service as ``python -m services.<name>``,
started with ``subprocess`` (fork + exec: a fresh interpreter, never a forked copy of this one).
A service counts as ready when its liveliness token ``services/<name>`` is seen. A process that
exits while the stack runs is started again after a backoff (0.5 s, doubling up to 30 s, back to
0.5 s once it has stayed up for a minute); every restart is logged. ``stop()`` (and Ctrl-C or
SIGTERM for ``groundling up``) sends SIGTERM to the services, then to the router, and SIGKILLs
what has not exited after a grace period.

One child process and its restarts: :class:`deploy.supervised.Supervised`.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from common.keys import Keys
from common.runtime import configure_logging, stop_on_signals, wait_for_stop
from common.zenoh_config import DEFAULT_ENDPOINT
from deploy.deployment import ETC, Deployment, load_deployment, local_endpoint, materialize
from deploy.router import router_token
from deploy.supervised import Supervised

log = logging.getLogger("groundling.launcher")

class Stack:
    """A router and services run and supervised as child processes.

    Parameters
    ----------
    deployment : str, Path or Deployment
        A deployment file (``"one-host"``, ``"robot"``, ``"workstation"`` or a path).
    listen : list of str, optional
        Endpoints the router listens on, replacing its configuration's (default: the file's,
        or ``tcp/127.0.0.1:7447``).
    connect : list of str, optional
        Routers this one links to, replacing its configuration's.
    etc : path
        Where certificates and ``passwords.txt`` are (replaces ``/etc/groundling`` in configs).
    namespace : str, optional
        Key prefix for every service (one per robot); default the deployment's.
    services : list of str, optional
        Run only these of the deployment's services.
    run_dir : path, optional
        Logs, materialized configurations and (unless ``state_dir``) service state; default a
        fresh temporary directory.
    state_dir : path, optional
        Parent of each stateful service's ``--state-dir``.
    router : bool
        Run the deployment's router (False: the services join ``connect``'s router instead).
    extra_args : dict, optional
        Service name -> more command-line arguments.
    """

    def __init__(self, deployment: str | os.PathLike | Deployment = "one-host", *, listen: list[str] | None = None,
                 connect: list[str] | None = None, etc: str | os.PathLike = ETC, namespace: str | None = None,
                 services: list[str] | None = None, run_dir: str | os.PathLike | None = None,
                 state_dir: str | os.PathLike | None = None, router: bool = True,
                 extra_args: dict[str, list[str]] | None = None, grace: float = 15.0):
        self.deployment = deployment if isinstance(deployment, Deployment) else load_deployment(deployment)
        dep = self.deployment
        self.etc = str(etc)
        self.keys = Keys(namespace if namespace is not None else dep.namespace)
        self.grace = grace
        self._tmp = None
        if run_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="groundling-")
            run_dir = self._tmp.name
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.state_dir = Path(state_dir) if state_dir else self.run_dir / "state"
        py = sys.executable
        self.processes: dict[str, Supervised] = {}
        self._has_router = router
        if router:
            router_listen = listen
            if router_listen is None and dep.router_config is None:
                router_listen = [DEFAULT_ENDPOINT]
            rconf = materialize(dep.router_config, self.run_dir / "zenoh" / "router.json5", mode="router",
                                etc=self.etc, user=dep.router_user, listen=router_listen, connect=connect)
            endpoints = json.loads(zenoh.Config.from_file(str(rconf)).get_json("listen/endpoints"))
            self.endpoint = local_endpoint(list(endpoints))
            self.processes["router"] = Supervised(
                "router", [py, "-m", "deploy.router", "--zenoh-config", str(rconf), "--name", dep.name],
                router_token(dep.name), self.run_dir / "router.log")
        else:
            if not connect:
                raise ValueError("without a router of its own the stack needs connect=[endpoint]")
            self.endpoint = connect[0]
        wanted = services if services is not None else [s.name for s in dep.services]
        known = {s.name: s for s in dep.services}
        for name in wanted:
            if name not in known:
                raise ValueError(f"{name!r} is not a service of deployment {dep.name!r} ({', '.join(known)})")
            spec = known[name]
            conf = materialize(Path(spec.zenoh_config) if spec.zenoh_config else None,
                               self.run_dir / "zenoh" / f"{name}.json5", mode="client", etc=self.etc,
                               user=spec.user, listen=[], connect=[self.endpoint])
            argv = [py, "-m", spec.module_name, "--mode", "client", "--zenoh-config", str(conf)]
            if self.keys.namespace:
                argv += ["--namespace", self.keys.namespace]
            if spec.state:
                argv += ["--state-dir", str(self.state_dir / name)]
            argv += spec.args + (extra_args or {}).get(name, [])
            self.processes[name] = Supervised(name, argv, self.keys.service(name), self.run_dir / f"{name}.log")
        self._client_conf = materialize(dep.process_config, self.run_dir / "zenoh" / "client.json5", mode="client",
                                        etc=self.etc, user=dep.client_user, listen=[], connect=[self.endpoint])
        if dep.driver_user:
            # The robot driver (or the simulator) is not supervised here, but it needs a ready
            # configuration: `groundling simulate --zenoh-config <run-dir>/zenoh/driver.json5`.
            materialize(dep.process_config, self.run_dir / "zenoh" / "driver.json5", mode="client", etc=self.etc,
                        user=dep.driver_user, listen=[], connect=[self.endpoint])
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._alive: set[str] = set()
        self._watcher: zenoh.Session | None = None
        self._liveliness_sub = None
        self._monitor: threading.Thread | None = None

    # -- lifetime ----------------------------------------------------------------------------------

    def start(self, timeout: float = 120.0) -> Stack:
        """Start the router, then the services; return once every one is ready (or raise)."""
        try:
            if "router" in self.processes:
                self._start_and_wait(["router"], timeout)
            self._open_watcher()
            self._start_and_wait([n for n in self.processes if n != "router"], timeout)
        except BaseException:
            self.stop()
            raise
        self._monitor = threading.Thread(target=self._supervise, name="groundling-supervisor", daemon=True)
        self._monitor.start()
        return self

    def _start_and_wait(self, names: list[str], timeout: float) -> None:
        for n in names:
            self.processes[n].spawn()
            log.info("started %s (pid %d)", n, self.processes[n].pid)
        deadline = time.monotonic() + timeout
        pending = list(names)
        while pending:
            for n in list(pending):
                p = self.processes[n]
                if not p.running():
                    raise RuntimeError(f"{n} exited with code {p.proc.returncode} while starting; "
                                       f"its log ({p.log_path}):\n{self.log_tail(n)}")
                if self._token_seen(p.ready_key):
                    pending.remove(n)
                    log.info("%s is ready", n)
            if pending and time.monotonic() > deadline:
                raise TimeoutError(f"not ready after {timeout:.0f} s: {', '.join(pending)}\n"
                                   + "\n".join(f"--- {n}:\n{self.log_tail(n)}" for n in pending))
            if pending:
                time.sleep(0.1)

    def _open_watcher(self) -> None:
        self._watcher = zenoh.open(zenoh.Config.from_file(str(self._client_conf)))

        def on_token(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._alive.add(key)
                else:
                    self._alive.discard(key)
            log.info("%s %s", key, "is alive" if sample.kind == zenoh.SampleKind.PUT else "is gone")

        lv = self._watcher.liveliness()
        self._liveliness_sub = lv.declare_subscriber(self.keys.key("services/**"), on_token, history=True)
        self._router_sub = (lv.declare_subscriber("services/router/*", on_token, history=True)
                            if self.keys.namespace else None)

    def _token_seen(self, key: str) -> bool:
        with self._lock:
            if key in self._alive:
                return True
        if self._watcher is None:
            # Before the watcher exists (router start) ask the router directly.
            try:
                with zenoh.open(zenoh.Config.from_file(str(self._client_conf))) as s:
                    return any(r.ok is not None for r in s.liveliness().get(key, timeout=1.0))
            except Exception:
                return False
        return False

    def _supervise(self) -> None:
        while not self._stopping.wait(0.2):
            now = time.monotonic()
            for p in self.processes.values():
                if self._stopping.is_set():
                    return
                p.tend(now)

    def stop(self) -> None:
        """Stop every process: services first, then the router; idempotent."""
        self._stopping.set()
        if self._monitor is not None and self._monitor is not threading.current_thread():
            self._monitor.join(5)
        services = [p for n, p in self.processes.items() if n != "router"]
        for p in services:
            p.terminate()
        for p in services:
            p.wait(self.grace)
        for sub in (self._liveliness_sub, getattr(self, "_router_sub", None)):
            if sub is not None:
                try:
                    sub.undeclare()
                except Exception:
                    pass
        if self._watcher is not None:
            self._watcher.close()
            self._watcher = None
        if "router" in self.processes:
            self.processes["router"].terminate()
            self.processes["router"].wait(self.grace)
        log.info("stack stopped")

    def close(self) -> None:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()

    def __enter__(self) -> Stack:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- what tests, the demo and operators use ----------------------------------------------------

    def client_config(self, user: str | None = None) -> zenoh.Config:
        """A client configuration for this stack's router, as ``user`` (default the deployment's
        client user; its password from ``<etc>/passwords.txt``)."""
        if user is None:
            return zenoh.Config.from_file(str(self._client_conf))
        path = materialize(self.deployment.process_config, self.run_dir / "zenoh" / f"as-{user}.json5", mode="client",
                           etc=self.etc, user=user, listen=[], connect=[self.endpoint])
        return zenoh.Config.from_file(str(path))

    def process_config(self, name: str) -> Path:
        """The materialized Zenoh configuration of process ``name``."""
        return self.run_dir / "zenoh" / f"{name}.json5"

    def alive(self) -> set[str]:
        """Liveliness keys currently seen (services and routers)."""
        with self._lock:
            return set(self._alive)

    def is_ready(self, name: str) -> bool:
        p = self.processes[name]
        return p.running() and p.restart_at is None and self._token_seen(p.ready_key)

    def wait_ready(self, name: str, timeout: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.is_ready(name):
                return True
            time.sleep(0.1)
        return False

    def kill(self, name: str, sig: int = signal.SIGKILL) -> int:
        """Send ``sig`` to process ``name`` (a crash, for fault tests); returns its pid."""
        p = self.processes[name]
        pid = p.pid
        p.proc.send_signal(sig)
        p.proc.wait(10)
        return pid

    @property
    def restarts(self) -> dict[str, int]:
        return {n: p.restarts for n, p in self.processes.items()}

    def log_tail(self, name: str, n: int = 40) -> str:
        path = self.processes[name].log_path
        try:
            return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
        except FileNotFoundError:
            return "(no log)"


# -- groundling up ---------------------------------------------------------------------------------

def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="one-host", metavar="FILE",
                        help="deployment file: one-host, robot, workstation, or a path")
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help=f"router endpoint (repeatable; replaces the config's; {DEFAULT_ENDPOINT} in one-host)")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="another router to link to (repeatable; replaces the config's)")
    parser.add_argument("--namespace", default=None, metavar="NS", help="key prefix of this robot")
    parser.add_argument("--etc", default=ETC, metavar="DIR", help="certificates and passwords.txt")
    parser.add_argument("--service", action="append", default=None, metavar="NAME",
                        help="run only this service of the deployment (repeatable)")
    parser.add_argument("--no-services", action="store_true", help="run the router only")
    parser.add_argument("--no-router", action="store_true",
                        help="run the services only, joining the router named by --connect ("
                             f"{DEFAULT_ENDPOINT} when not given): one workstation router, one `up` per robot namespace")
    parser.add_argument("--run-dir", default="run", metavar="DIR", help="logs and materialized configs")
    parser.add_argument("--state-dir", default="state", metavar="DIR", help="service state")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="least severe log lines written")


def run(name: str, args: argparse.Namespace) -> int:
    configure_logging("launcher", args.log_level)
    stop = stop_on_signals(log)
    try:
        services = [] if args.no_services else args.service
        connect = args.connect or ([DEFAULT_ENDPOINT] if args.no_router else None)
        stack = Stack(args.config, listen=args.listen, connect=connect, etc=args.etc, namespace=args.namespace,
                      services=services, run_dir=args.run_dir, state_dir=args.state_dir, router=not args.no_router)
        stack.start()
    except (ValueError, FileNotFoundError, RuntimeError, TimeoutError) as exc:
        log.error("%s", exc)
        return 1
    log.info("up: router at %s; services %s; logs in %s; Ctrl-C stops", stack.endpoint,
             ", ".join(n for n in stack.processes if n != "router") or "none", stack.run_dir)
    try:
        wait_for_stop(stop)
    finally:
        stack.stop()
    return 0
