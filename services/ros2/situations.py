"""Situations cut from a robot's continuous streams: pure, messages with times in, situations out.

A real robot has no situation IDs, only streams: clouds from its camera, joint states, base
velocity commands and, from a speech recogniser, the tutor's sentences. :class:`SituationCutter`
turns them into the contract's situations by this rule (times are the messages' stamps, s):

1. **An utterance opens a situation.** Its ID is ``<namespace or "ros2">-<UTC time of the
   utterance, ms>`` (``hsr1-20261217T231500.123``). An utterance while a situation is open
   closes that one first (its action ends at the new utterance).
2. **Its object frame is the first complete cloud stamped at or after the utterance** (complete:
   decoded, and at least one valid point). Later clouds are ignored.
3. **Its action is the joint stream from the first motion after the utterance** (less
   ``pre_roll`` s) **until the robot has been still for** ``quiet_time`` **s** (ending
   ``post_roll`` s after the last motion), or until the next utterance, or at most ``max_action``
   s (a robot that never comes to rest, with a warning). Motion: a joint's position,
   averaged over ``smooth`` s, moved more than its threshold from where it last rested
   (:data:`DEFAULT_THRESHOLDS`), the averaged base velocity exceeds its threshold, or the gripper
   closes (see :class:`~services.ros2.convert.JointMap`).
4. **It closes** once the action is over, or no motion came within ``motion_timeout`` s of the
   utterance (then without an action, with a warning), and it has its cloud, or none came within
   ``cloud_timeout`` s (then without one, with a warning). A situation with neither a cloud nor an
   action is dropped with a warning. Closing yields a :class:`CutSituation`: the Utterance, the
   PointCloud and the action as seq-numbered JointSamples chunks of ``chunk_seconds``, the last
   with ``end``.
5. **A clock that jumps back** (a message stamped more than ``clock_tolerance`` s before the
   newest stamp of its own stream: a bag looping, a robot restarted) drops the open situation with
   a warning and starts over from the new time. Disorder between streams (a large cloud delivered
   after the joint states stamped after it) is no jump; within a stream, up to
   ``clock_tolerance`` is accepted.
6. Motion while no situation is open (the tutor resetting the robot between situations) belongs
   to none.

:meth:`SituationCutter.flush` closes what is open at the end of a recording as if every timeout
had passed.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime, timezone

import numpy as np

from common.messages import JointSamples, PointCloud, Utterance
from services.ros2.convert import POSITION_CHANNELS, JointMap, joint_samples

#: Motion thresholds per channel: m (torso), rad (arm, wrist, gripper opening), m/s (base). Well
#: above encoder noise after ``smooth`` s of averaging (a few mm or mrad), well below a stroke.
DEFAULT_THRESHOLDS = {"torso_lift": 0.01, "arm_flex": 0.03, "wrist_roll": 0.03, "gripper": 0.02,
                      "base_velocity": 0.03}
_JOINTS = POSITION_CHANNELS + ("gripper",)


@dataclass(frozen=True)
class CutterConfig:
    """The cutting rule's parameters (module docstring), seconds unless said otherwise."""

    quiet_time: float = 2.0
    pre_roll: float = 0.5
    post_roll: float = 0.5
    smooth: float = 0.25
    motion_timeout: float = 15.0
    max_action: float = 120.0
    cloud_timeout: float = 5.0
    clock_tolerance: float = 0.5
    chunk_seconds: float = 1.0
    thresholds: dict = field(default_factory=lambda: dict(DEFAULT_THRESHOLDS))

    def __post_init__(self):
        for name in ("quiet_time", "pre_roll", "post_roll", "smooth", "motion_timeout", "max_action", "cloud_timeout",
                     "clock_tolerance", "chunk_seconds"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0) or (name == "chunk_seconds" and v == 0):
                raise ValueError(f"cutter: {name} must be a finite number >= 0 (chunk_seconds > 0), got {v}")
        unknown = set(self.thresholds) - set(DEFAULT_THRESHOLDS)
        if unknown:
            raise ValueError(f"cutter: unknown motion thresholds {sorted(unknown)}")


@dataclass
class CutSituation:
    """A closed situation: what goes out on ``robot/utterance``, ``robot/cloud``, ``robot/joints``."""

    situation: str
    utterance: Utterance
    cloud: PointCloud | None
    joints: list[JointSamples]

    @property
    def messages(self) -> list:
        """The messages in publishing order: utterance, cloud (if any), joint chunks."""
        return [self.utterance, *([self.cloud] if self.cloud is not None else []), *self.joints]


@dataclass
class _Open:
    situation: str
    t: float
    text: str
    cloud: PointCloud | None = None
    onset: float | None = None
    last_motion: float | None = None


def situation_id(prefix: str, t: float) -> str:
    """``<prefix>-<UTC time, ms>`` of a stamp ``t`` in s since the epoch."""
    ms = int(math.floor(t * 1000))
    when = datetime.fromtimestamp(ms // 1000, tz=timezone.utc)
    return f"{prefix}-{when:%Y%m%dT%H%M%S}.{ms % 1000:03d}"


class SituationCutter:
    """Cuts situations from time-stamped messages (module docstring for the rule).

    Feed messages in arrival order; every ``on_*`` method returns the situations that closed
    (usually none). Pure: no clock of its own, no I/O besides log lines.

    Parameters
    ----------
    namespace : str, optional
        Prefix of the situation IDs (``"ros2"`` when None).
    config : CutterConfig
    joint_map : JointMap
        For the gripper's closing threshold and the base velocity command's timeout.
    log : logging.Logger
    """

    def __init__(self, namespace: str | None = None, config: CutterConfig | None = None,
                 joint_map: JointMap | None = None, log: logging.Logger | None = None):
        self.prefix = (namespace or "ros2").replace("/", "-")
        self.config = config or CutterConfig()
        self.joint_map = joint_map or JointMap()
        self.log = log or logging.getLogger("groundling.ros2")
        self.now = -math.inf
        self._latest: dict[str, float] = {}
        self.dropped = 0
        self._ids: set[str] = set()
        self._reset()

    def _reset(self) -> None:
        self.open: _Open | None = None
        self._t: list[float] = []
        self._pos: dict[str, list[float]] = {c: [] for c in _JOINTS}
        self._last = dict.fromkeys(_JOINTS, math.nan)  # held values for partial JointState messages
        self._twist_t: list[float] = []
        self._twist_v: list[float] = []
        self._window: deque = deque()  # (t, values) within `smooth` s, for the averages
        self._rest = dict.fromkeys((*_JOINTS,), math.nan)

    # -- inputs --------------------------------------------------------------------------------

    def on_utterance(self, t: float, text: str) -> list[CutSituation]:
        """The speech recogniser's text at ``t``: closes the open situation and opens one."""
        out = self._clock(t, "utterance")
        if self.open is not None:
            out += self._close(reason="the next utterance")
        sid = situation_id(self.prefix, t)
        k = 1
        while sid in self._ids:
            sid, k = f"{situation_id(self.prefix, t)}-{k}", k + 1
        self._ids.add(sid)
        self.open = _Open(sid, t, text)
        self._rest = {c: self._average(c) for c in _JOINTS}
        self.log.info("%s: opened by %r", sid, text)
        return out

    def on_cloud(self, cloud: PointCloud) -> list[CutSituation]:
        """A converted cloud (its ``stamp`` is its time); the first complete one after the utterance
        becomes the open situation's object frame."""
        out = self._clock(cloud.stamp, "cloud")
        s = self.open
        if s is not None and s.cloud is None and cloud.stamp >= s.t:
            if cloud.points.shape[0] and np.isfinite(cloud.points).all(axis=1).any():
                s.cloud = cloud
            else:
                self.log.warning("%s: cloud at %.3f has no valid point; waiting for the next", s.situation,
                                 cloud.stamp)
        return out + self._check(cloud.stamp)

    def on_joints(self, t: float, positions: dict[str, float]) -> list[CutSituation]:
        """One JointState's mapped positions (:func:`~services.ros2.convert.joint_positions`) at ``t``;
        joints it lacks keep their last value."""
        out = self._clock(t, "joints")
        if self._t and t <= self._t[-1]:
            return out  # a sample not newer than the last (a repeat, small disorder) adds nothing
        for c in _JOINTS:
            v = positions.get(c)
            if v is not None and math.isfinite(v):
                self._last[c] = float(v)
            self._pos[c].append(self._last[c])
        self._t.append(t)
        self._window.append((t, dict(self._last)))
        while self._window and self._window[0][0] < t - self.config.smooth:
            self._window.popleft()
        self._detect(t)
        self._trim()
        return out + self._check(t)

    def on_twist(self, t: float, forward: float) -> list[CutSituation]:
        """A base velocity command (m/s forward) at ``t``."""
        out = self._clock(t, "twist")
        if self._twist_t and t < self._twist_t[-1]:
            return out
        self._twist_t.append(t)
        self._twist_v.append(float(forward))
        return out + self._check(t)

    def advance(self, t: float) -> list[CutSituation]:
        """Let time pass without a message (a live service's timer): closes what timed out."""
        if t < self.now:
            return []
        self.now = t
        return self._check(t)

    def flush(self) -> list[CutSituation]:
        """Close the open situation as at the end of a recording."""
        if self.open is None:
            return []
        return self._close(reason="the end of the stream")

    # -- the rule ------------------------------------------------------------------------------

    def _clock(self, t: float, stream: str) -> list[CutSituation]:
        if not math.isfinite(t):
            raise ValueError(f"stamp {t} is not finite")
        latest = self._latest.get(stream, -math.inf)
        if t < latest - self.config.clock_tolerance:
            back = latest - t
            if self.open is not None:
                self.dropped += 1
                self.log.warning("%s dropped: the clock jumped back by %.3f s (a bag looping or a robot "
                                 "restarted); starting over at %.3f", self.open.situation, back, t)
            else:
                self.log.warning("the clock jumped back by %.3f s; starting over at %.3f", back, t)
            self._reset()
            self.now = t
            self._latest = {stream: t}
            return []
        self._latest[stream] = max(latest, t)
        self.now = max(self.now, t)
        return []

    def _average(self, c: str) -> float:
        vals = [v[c] for _, v in self._window if math.isfinite(v[c])]
        return sum(vals) / len(vals) if vals else math.nan

    def _detect(self, t: float) -> None:
        s = self.open
        if s is None:
            return
        th = self.config.thresholds
        moved = False
        for c in _JOINTS:
            a = self._average(c)
            if not math.isfinite(a):
                continue
            if not math.isfinite(self._rest[c]):
                self._rest[c] = a
            elif abs(a - self._rest[c]) > th[c]:
                self._rest[c] = a
                moved = True
        if self._twist_t and t - self._twist_t[-1] <= self.joint_map.twist_timeout:
            k = bisect.bisect_right(self._twist_t, t - self.config.smooth)
            recent = self._twist_v[k:] or self._twist_v[-1:]
            if abs(sum(recent) / len(recent)) > th["base_velocity"]:
                moved = True
        if len(self._t) >= 2:
            g0, g1 = self._pos["gripper"][-2], self._pos["gripper"][-1]
            dt = self._t[-1] - self._t[-2]
            if dt > 0 and (g1 - g0) / dt < -abs(self.joint_map.closing_threshold):
                moved = True
        if moved and t >= s.t:
            if s.onset is None:
                s.onset = t
            s.last_motion = t

    def _trim(self) -> None:
        """Keep only the samples a situation may still need."""
        s = self.open
        if s is not None and s.onset is not None:
            return
        keep_from = self.now - self.config.pre_roll - self.config.smooth - 1.0
        if s is not None:
            keep_from = min(keep_from, s.t - self.config.pre_roll)
        i = bisect.bisect_left(self._t, keep_from)
        if i > 256:  # trim in batches: list slicing per sample would be quadratic
            self._t = self._t[i:]
            for c in _JOINTS:
                self._pos[c] = self._pos[c][i:]
        j = bisect.bisect_left(self._twist_t, keep_from) - 1  # the command in force at keep_from stays
        if j > 256:
            self._twist_t, self._twist_v = self._twist_t[j:], self._twist_v[j:]

    def _check(self, t: float) -> list[CutSituation]:
        s = self.open
        if s is None:
            return []
        c = self.config
        if s.onset is not None:
            action_over = t - s.last_motion >= c.quiet_time
            if not action_over and t - s.onset >= c.max_action:
                self.log.warning("%s: still moving %g s after the first motion; the action is cut there",
                                 s.situation, c.max_action)
                s.last_motion = min(s.last_motion, s.onset + c.max_action - c.post_roll)
                action_over = True
        else:
            action_over = t - s.t >= c.motion_timeout
        cloud_settled = s.cloud is not None or t - s.t >= c.cloud_timeout
        if action_over and cloud_settled:
            return self._close(reason=None)
        return []

    def _close(self, reason: str | None) -> list[CutSituation]:
        s, self.open = self.open, None
        c = self.config
        end_at = None
        if s.onset is not None:
            end_at = s.last_motion + c.post_roll
            if reason == "the next utterance":
                end_at = min(end_at, self.now)
        joints = self._action(s.situation, s.onset - c.pre_roll, end_at) if s.onset is not None else []
        if s.onset is not None and not joints:
            self.log.warning("%s: motion seen but no joint samples kept", s.situation)
        if s.onset is None:
            self.log.warning("%s: no motion before %s; closed without an action", s.situation,
                             reason or f"{c.motion_timeout:g} s after the utterance")
        if s.cloud is None:
            self.log.warning("%s: no complete cloud before %s; closed without an object frame", s.situation,
                             reason or f"{c.cloud_timeout:g} s after the utterance")
        if s.cloud is None and not joints:
            self.dropped += 1
            self.log.warning("%s dropped: neither a cloud nor an action", s.situation)
            return []
        cloud = None
        if s.cloud is not None:
            cloud = PointCloud(situation=s.situation, points=s.cloud.points, width=s.cloud.width,
                               height=s.cloud.height, colors=s.cloud.colors, stamp=s.cloud.stamp,
                               frame=s.cloud.frame, viewpoint=s.cloud.viewpoint)
        self.log.info("%s: closed (%s, %d joint chunks%s)", s.situation, "cloud" if cloud else "no cloud",
                      len(joints), f", by {reason}" if reason else "")
        return [CutSituation(s.situation, Utterance(situation=s.situation, text=s.text), cloud, joints)]

    def _action(self, situation: str, start: float, end: float) -> list[JointSamples]:
        t = np.asarray(self._t)
        lo, hi = int(np.searchsorted(t, start)), int(np.searchsorted(t, end, side="right"))
        if hi <= lo:
            return []
        pos = {ch: np.asarray(self._pos[ch][lo:hi]) for ch in _JOINTS}
        previous = (float(t[lo - 1]), self._pos["gripper"][lo - 1]) if lo > 0 else None
        ts = t[lo:hi]
        edges = np.searchsorted(ts, np.arange(ts[0], ts[-1] + self.config.chunk_seconds, self.config.chunk_seconds))
        edges = np.unique(np.append(edges, ts.size))
        edges = edges[edges > 0]
        chunks, a = [], 0
        for seq, b in enumerate(edges):
            prev = previous if a == 0 else (float(ts[a - 1]), float(pos["gripper"][a - 1]))
            chunks.append(joint_samples(situation, ts[a:b], {ch: v[a:b] for ch, v in pos.items()}, self.joint_map,
                                        twist_t=np.asarray(self._twist_t), twist_v=np.asarray(self._twist_v),
                                        previous_gripper=prev, seq=seq, end=b == ts.size))
            a = b
        return chunks
