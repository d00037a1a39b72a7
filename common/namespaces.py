"""One workstation service serving several robots' namespaces (a fleet).

``--namespace NS`` gives a service one robot. ``--namespaces hsr1,hsr2`` (repeatable) gives it
several, and ``--namespaces '*'`` every one-level namespace that publishes, so that a robot joining
the fleet needs no restart of the workstation. The service subscribes to each pattern's inputs
(``hsr1/features/object`` or ``*/features/object``) and reads the robot's namespace from the key
of each sample.

Inside the service a situation is named ``<namespace>:<situation>`` (:func:`qualify`): two robots
may both call a situation ``sit-7``, and one pooled store must keep them apart. A namespace has no
``:`` (:data:`common.keys.Keys` allows letters, digits, ``_``, ``-`` and ``/``), so a qualified
name splits unambiguously at its first ``:`` (:func:`split`). On the wire a robot only ever sees its
own situations under its own keys, unqualified, as the contract says.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from common.keys import Keys

WILDCARD = "*"
SEPARATOR = ":"


def add_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--namespaces`` option of the services that can serve a fleet."""
    parser.add_argument("--namespaces", action="append", default=None, metavar="NS[,NS...]",
                        help="serve several robots' namespaces at once, their percepts pooled (repeatable, "
                             "comma-separated; '*' = every one-level namespace). Excludes --namespace")


def from_args(args: argparse.Namespace) -> Namespaces | None:
    """The namespaces of ``--namespaces``, or None when the service serves one (``--namespace``).

    Raises
    ------
    ValueError
        A malformed name, or ``--namespaces`` together with ``--namespace``.
    """
    given = getattr(args, "namespaces", None)
    if not given:
        return None
    if getattr(args, "namespace", None):
        raise ValueError("give --namespace NS (one robot) or --namespaces NS,... (a fleet), not both")
    return Namespaces([n for arg in given for n in arg.split(",") if n.strip()])


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Exit with a usage error (argparse's) when ``--namespaces`` is malformed."""
    try:
        from_args(args)
    except ValueError as exc:
        parser.error(str(exc))


def qualify(namespace: str, situation: str) -> str:
    """``("hsr1", "sit-7")`` -> ``"hsr1:sit-7"``: the name a pooled store keeps a situation under."""
    return f"{namespace}{SEPARATOR}{situation}"


def split(name: str) -> tuple[str, str]:
    """Inverse of :func:`qualify`: ``"hsr1:sit-7"`` -> ``("hsr1", "sit-7")``."""
    namespace, sep, situation = name.partition(SEPARATOR)
    if not sep or not namespace or not situation:
        raise ValueError(f"{name!r} is not a namespace-qualified situation name")
    return namespace, situation


class Namespaces:
    """The namespaces one service serves: explicit names and/or the one-level wildcard ``*``.

    Parameters
    ----------
    names : sequence of str
        Namespaces such as ``"hsr1"`` or ``"lab/hsr1"``, or ``"*"``.
    """

    def __init__(self, names: Sequence[str]):
        names = [n.strip().strip("/") for n in names]
        if not names:
            raise ValueError("--namespaces needs at least one namespace (or '*')")
        self.wildcard = WILDCARD in names
        self.names = sorted({Keys(n).namespace for n in names if n != WILDCARD})
        if not self.wildcard and len(self.names) != len([n for n in names if n != WILDCARD]):
            raise ValueError(f"namespace named twice in {names}")

    @property
    def patterns(self) -> list[str]:
        """Key prefixes to subscribe and answer under (``*`` covers the explicit one-level names)."""
        if self.wildcard:
            return [WILDCARD] + [n for n in self.names if "/" in n]
        return list(self.names)

    def keys(self, suffix: str) -> list[str]:
        """Key expressions of ``suffix`` (e.g. ``"features/object"``) in every namespace served."""
        return [f"{p}/{suffix}" for p in self.patterns]

    def namespace_of(self, key: str, suffix: str) -> str:
        """The namespace of a sample's or a query's key (``"hsr1/features/object"`` -> ``"hsr1"``).

        Raises
        ------
        ValueError
            The key is not ``<namespace>/<suffix>`` of a namespace served.
        """
        key = str(key)
        tail = "/" + suffix
        if not key.endswith(tail):
            raise ValueError(f"key {key!r} does not end in {tail!r}")
        namespace = key[:-len(tail)]
        if namespace not in self.names and not (self.wildcard and namespace and "/" not in namespace
                                                and WILDCARD not in namespace):
            raise ValueError(f"key {key!r} is not under a namespace served ({self.patterns})")
        Keys(namespace)  # validates the characters
        return namespace

    def declare_tokens(self, session: Any, service: str) -> list:
        """Liveliness tokens ``<pattern>/services/<service>``, so that each robot sees the service."""
        return [session.liveliness().declare_token(f"{p}/services/{service}") for p in self.patterns]


class PerNamespace:
    """Things made once per namespace, on first use (a publisher for a robot that just joined).

    Parameters
    ----------
    make : callable
        ``make(namespace) -> object``.
    """

    def __init__(self, make: Callable[[str], Any]):
        self._make = make
        self.items: dict[str, Any] = {}

    def __getitem__(self, namespace: str) -> Any:
        item = self.items.get(namespace)
        if item is None:
            item = self.items[namespace] = self._make(namespace)
        return item

    def values(self) -> Iterable[Any]:
        return list(self.items.values())


def route_relabels(situation: str, percepts: list[str], relabeled: dict[str, list[str]]
                   ) -> list[tuple[str, str, list[str], dict[str, list[str]]]]:
    """Split one pooled clustering result into one message per namespace it touches.

    Parameters
    ----------
    situation : str
        Qualified name of the situation clustered (or repeated).
    percepts : list of str
        Its percepts.
    relabeled : dict
        Qualified name -> new percepts, for earlier situations of any namespace.

    Returns
    -------
    list of (namespace, situation, percepts, relabeled)
        Unqualified names. The situation's own namespace first, with its situation; every other
        namespace with a relabeled situation gets a message whose ``situation`` is the first of them
        (with its new percepts) and whose ``relabeled`` holds the rest: for a receiver, a
        PerceptClusters for a situation it already learned is a relabel.
    """
    own_ns, own = split(situation)
    groups: dict[str, dict[str, list[str]]] = {own_ns: {}}
    for name, new in relabeled.items():
        ns, sit = split(name)
        groups.setdefault(ns, {})[sit] = new
    out = [(own_ns, own, percepts, groups.pop(own_ns))]
    for ns, sits in groups.items():
        first = next(iter(sits))
        out.append((ns, first, sits.pop(first), sits))
    return out
