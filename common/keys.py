"""Key expressions of the wire contract, under an optional namespace.

``Keys("hsr1").cloud == "hsr1/robot/cloud"``: a namespace per robot lets several robots share one
router and one workstation.
"""

from __future__ import annotations

import re

_NAMESPACE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


class Keys:
    """The contract's keys, prefixed by ``namespace`` when one is given."""

    def __init__(self, namespace: str | None = None):
        namespace = (namespace or "").strip("/") or None
        if namespace is not None and not _NAMESPACE.match(namespace):
            raise ValueError(f"namespace {namespace!r}: use letters, digits, '_' and '-' separated by '/'")
        self.namespace = namespace

    def key(self, suffix: str) -> str:
        """``suffix`` under the namespace."""
        return f"{self.namespace}/{suffix}" if self.namespace else suffix

    @property
    def cloud(self) -> str:
        return self.key("robot/cloud")

    @property
    def joints(self) -> str:
        return self.key("robot/joints")

    @property
    def utterance(self) -> str:
        return self.key("robot/utterance")

    @property
    def feedback(self) -> str:
        return self.key("robot/feedback")

    @property
    def object_features(self) -> str:
        return self.key("features/object")

    @property
    def action_features(self) -> str:
        return self.key("features/action")

    @property
    def clusters(self) -> str:
        return self.key("percepts/clusters")

    @property
    def mappings(self) -> str:
        return self.key("grounding/mappings")

    @property
    def interpret(self) -> str:
        return self.key("grounding/interpret")

    @property
    def updates(self) -> str:
        return self.key("grounding/updates")

    def service(self, name: str) -> str:
        """Liveliness token key of service ``name``."""
        return self.key(f"services/{name}")

    @property
    def services(self) -> str:
        """Wildcard matching every service's liveliness token."""
        return self.key("services/*")
