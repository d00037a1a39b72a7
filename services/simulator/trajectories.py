"""Joint streams of the paper's five actions as a human teleoperator drives them.

Roesler (2020) lets a human teleoperate a Toyota HSR through five actions and records five
channels: the torso lift, the arm flex and wrist roll joints, the base velocity and whether the
gripper is closing. The paper's Table 2 could not be consulted here, so the subaction sequences
below are designed from what the actions mean for an HSR standing in front of a table; they are
documented in ``docs/actions.md``:

=========  =============================================================================
action     subactions (in order)
=========  =============================================================================
lift up    arm down, close gripper, torso up
grab       arm down, wrist roll (align the hand with the object), close gripper
push       arm down, base forward (gripper open)
pull       arm down, close gripper, base backward
move       arm down, close gripper, torso up, base forward, torso down
=========  =============================================================================

A teleoperator is not a motion planner. Every stroke follows a joystick's trapezoidal speed
profile (0.15-0.5 s to reach the chosen speed, cruise, release) with its own amplitude and speed
drawn around a typical value; a pause of variable length comes before it, or a small overlap
with the previous stroke (the next joystick is touched before the previous motion settled). Now
and then the operator hesitates (the joint slows to a quarter or half of its speed without
stopping) or corrects (a joint stroke falls short, stops for 0.1-0.5 s, and is nudged the rest
of the way: still one subaction for the operator). The operator presses "next subaction"
shortly before starting each one: that press is the per-sample ``subaction`` mark. Joint
encoders add Gaussian noise; the base velocity, an odometry estimate, is noisier and ripples
while the base moves.

Everything here is pure numpy and seeded by the caller's :class:`numpy.random.Generator`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: The paper's five actions, in the order of its Table 1.
ACTIONS: tuple[str, ...] = ("lift up", "grab", "push", "pull", "move")

#: The five channels of the wire contract, with their units.
CHANNELS: tuple[str, ...] = ("torso_lift", "arm_flex", "wrist_roll", "base_velocity", "gripper_closing")

#: Subaction sequence of each action (see the module docstring).
SUBACTIONS: dict[str, tuple[str, ...]] = {
    "lift up": ("arm_down", "close_gripper", "torso_up"),
    "grab": ("arm_down", "wrist_roll", "close_gripper"),
    "push": ("arm_down", "base_forward"),
    "pull": ("arm_down", "close_gripper", "base_backward"),
    "move": ("arm_down", "close_gripper", "torso_up", "base_forward", "torso_down"),
}

#: Encoder / odometry noise (standard deviation, in the channel's unit).
NOISE_SD: dict[str, float] = {
    "torso_lift": 0.0015,     # m
    "arm_flex": 0.004,        # rad
    "wrist_roll": 0.004,      # rad
    "base_velocity": 0.008,   # m/s
}


@dataclass
class Trajectory:
    """One action's joint stream.

    Attributes
    ----------
    action : str
        One of :data:`ACTIONS`.
    t : ndarray of shape (T,), float64
        Sample times in seconds.
    channels : dict of str -> ndarray of shape (T,), float64
        The contract's five channels: ``torso_lift`` (m), ``arm_flex`` (rad), ``wrist_roll`` (rad),
        ``base_velocity`` (m/s, forward positive), ``gripper_closing`` (1 while closing, else 0).
    subaction : ndarray of shape (T,), int32
        The teleoperator's mark: index of the subaction in progress at each sample.
    subactions : tuple of str
        The names of the subactions, ``subactions[k]`` marked ``k``.
    motion : ndarray of shape (K, 2), float64
        Start and end time (s) of each subaction's motion, without the pause before it.
    """

    action: str
    t: np.ndarray
    channels: dict[str, np.ndarray]
    subaction: np.ndarray
    subactions: tuple[str, ...]
    motion: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def rate_hz(self) -> float:
        return float(1.0 / np.median(np.diff(self.t))) if self.t.size > 1 else 0.0


def _velocity_profile(n: int, ramp: int, rng: np.random.Generator) -> np.ndarray:
    """Joystick speed over ``n`` samples, peak 1: ramp up over ``ramp`` samples, cruise, ramp down.

    In about one stroke of six the operator hesitates: the speed drops to 25-50 % for a short
    while without stopping, so the motion stays one subaction.
    """
    ramp = max(1, min(ramp, n // 2))
    speed = np.ones(n)
    speed[:ramp] = np.linspace(0.0, 1.0, ramp + 1)[1:]
    speed[n - ramp:] = np.linspace(1.0, 0.0, ramp + 1)[:-1]
    if n > 4 * ramp + 20 and rng.random() < 0.17:
        length = int(rng.integers(max(2, n // 10), max(3, n // 4)))
        start = int(rng.integers(ramp + 1, max(ramp + 2, n - ramp - length - 1)))
        speed[start:start + length] *= rng.uniform(0.25, 0.5)
    return speed


def _progress(n: int, ramp: int, rng: np.random.Generator) -> np.ndarray:
    """Position progress 0 -> 1 over ``n`` samples of a joystick stroke (integrated speed)."""
    speed = _velocity_profile(n, ramp, rng)
    p = np.cumsum(speed)
    return p / p[-1]


def _stroke(name: str, rng: np.random.Generator, state: dict[str, float]) -> tuple[str, float, float]:
    """Channel, signed amplitude and duration (s) of one subaction as the operator performs it."""
    if name == "arm_down":
        amp = -rng.uniform(0.9, 1.6)                      # rad, arm from upright towards the table
        return "arm_flex", amp, abs(amp) / rng.uniform(0.35, 0.7)
    if name == "wrist_roll":
        amp = rng.uniform(0.4, 1.1)                       # rad, align the hand with the object
        return "wrist_roll", amp, amp / rng.uniform(0.4, 0.9)
    if name == "torso_up":
        amp = rng.uniform(0.10, 0.30)                     # m
        return "torso_lift", amp, amp / rng.uniform(0.04, 0.09)
    if name == "torso_down":
        amp = -rng.uniform(0.6, 1.0) * max(state["torso_lift"], 0.05)
        return "torso_lift", amp, abs(amp) / rng.uniform(0.04, 0.09)
    if name in ("base_forward", "base_backward"):
        v = rng.uniform(0.07, 0.20) * (1.0 if name == "base_forward" else -1.0)   # m/s
        return "base_velocity", v, rng.uniform(1.5, 4.0)
    if name == "close_gripper":
        return "gripper_closing", 1.0, rng.uniform(0.6, 1.5)
    raise ValueError(f"unknown subaction {name!r}")


def simulate_action(action: str, rng: np.random.Generator, *, rate_hz: float = 50.0, t0: float = 0.0,
                    noise: bool = True, noise_scale: float = 1.0) -> Trajectory:
    """Simulate one teleoperated execution of ``action``.

    Parameters
    ----------
    action : str
        One of :data:`ACTIONS`.
    rng : numpy.random.Generator
        Source of every random choice (amplitudes, speeds, pauses, hesitations, noise).
    rate_hz : float
        Sample rate of the joint stream (the HSR publishes joint states at about 50 Hz).
    t0 : float
        Time stamp of the first sample, s.
    noise : bool
        Add encoder and odometry noise (False gives the noiseless commanded motion).
    noise_scale : float
        Multiplies every noise level of :data:`NOISE_SD` and the odometry ripple (robustness runs).

    Returns
    -------
    Trajectory
    """
    if action not in SUBACTIONS:
        raise ValueError(f"unknown action {action!r}; expected one of {ACTIONS}")
    if rate_hz <= 0:
        raise ValueError("rate_hz must be positive")
    dt = 1.0 / rate_hz
    names = SUBACTIONS[action]
    state = {"torso_lift": rng.uniform(0.0, 0.05), "arm_flex": rng.uniform(-0.15, 0.0),
             "wrist_roll": rng.uniform(-0.1, 0.1), "base_velocity": 0.0, "gripper_closing": 0.0}

    # Plan the strokes on the time axis: pause, motion; the next stroke may overlap the end of
    # the previous one by a fraction of a second (the operator anticipates).
    plan = []                       # (channel, [(amplitude, start, duration), ...], mark time)
    now = rng.uniform(0.3, 1.0)     # idle before the first stroke
    prev_end = 0.0
    planned = dict(state)
    for k, name in enumerate(names):
        channel, amp, duration = _stroke(name, rng, planned)
        if k > 0:
            if rng.random() < 0.2:
                now = prev_end - rng.uniform(0.05, 0.25)          # overlap
            else:
                now = prev_end + rng.uniform(0.25, 1.5)           # pause
        # The mark comes with the operator's button press, up to 0.25 s before the motion.
        mark = now - rng.uniform(0.0, 0.25) if k > 0 else 0.0
        if k > 0:
            mark = max(mark, plan[-1][2] + dt)
        pieces = [(amp, now, duration)]
        if channel in ("torso_lift", "arm_flex", "wrist_roll") and rng.random() < 0.06:
            # A correction: the stroke falls a little short, the operator stops, then nudges the
            # joint the rest of the way. Still one subaction for the operator (one mark).
            f = rng.uniform(0.08, 0.2)
            gap, nudge = rng.uniform(0.1, 0.5), rng.uniform(0.3, 0.6)
            pieces = [((1.0 - f) * amp, now, duration * (1.0 - f)),
                      (f * amp, now + duration * (1.0 - f) + gap, nudge)]
        plan.append((channel, pieces, mark))
        if channel not in ("base_velocity", "gripper_closing"):
            planned[channel] += amp
        prev_end = pieces[-1][1] + pieces[-1][2]
    t_end = prev_end + rng.uniform(0.3, 1.0)
    n = int(np.ceil(t_end * rate_hz)) + 1
    t = np.arange(n) * dt

    channels = {c: np.full(n, state[c]) for c in CHANNELS}
    subaction = np.zeros(n, dtype=np.int32)
    motion = np.zeros((len(plan), 2))
    for k, (channel, pieces, mark) in enumerate(plan):
        motion[k] = (pieces[0][1], pieces[-1][1] + pieces[-1][2])
        subaction[t >= mark] = k
        for amp, start, duration in pieces:
            i0 = int(np.ceil(start * rate_hz))
            i1 = min(n, max(i0 + 2, int(np.ceil((start + duration) * rate_hz))))
            if channel == "gripper_closing":
                channels[channel][i0:i1] = 1.0
                continue
            # A teleoperator's joystick: 0.15-0.5 s to reach the chosen speed, cruise, release.
            ramp = int(rng.uniform(0.15, 0.5) * rate_hz)
            if channel == "base_velocity":
                channels[channel][i0:i1] += amp * _velocity_profile(i1 - i0, ramp, rng)
            else:
                channels[channel][i0:i1] += amp * _progress(i1 - i0, ramp, rng)
                channels[channel][i1:] += amp

    if noise:
        moving = channels["base_velocity"] != 0.0
        # Odometry ripple while driving (wheel slip, floor), slow compared with the sample rate.
        ripple = np.convolve(rng.normal(0.0, 0.02 * noise_scale, n), np.ones(10) / 10.0, mode="same")
        channels["base_velocity"] = channels["base_velocity"] + ripple * moving
        for c, sd in NOISE_SD.items():
            channels[c] = channels[c] + rng.normal(0.0, sd * noise_scale, n)
    return Trajectory(action=action, t=t + t0, channels=channels, subaction=subaction, subactions=names,
                      motion=motion + t0)


def split_into_chunks(traj: Trajectory, chunk_seconds: float = 1.0) -> list[dict]:
    """Cut a trajectory into consecutive chunks as a robot driver would stream it.

    Parameters
    ----------
    traj : Trajectory
    chunk_seconds : float
        Length of one chunk, s.

    Returns
    -------
    list of dict
        Each ``{"seq": i, "t": (T_i,), "channels": {name: (T_i,)}, "subaction": (T_i,), "end": bool}``,
        the fields of a JointSamples message without the situation; ``seq`` counts from 0 and ``end``
        is True on the last one.
    """
    if chunk_seconds <= 0:
        raise ValueError("chunk_seconds must be positive")
    edges = np.searchsorted(traj.t, np.arange(traj.t[0], traj.t[-1] + chunk_seconds, chunk_seconds))
    edges = np.unique(np.append(edges, traj.t.size))
    edges = edges[edges > 0]
    chunks, lo = [], 0
    for seq, hi in enumerate(edges):
        chunks.append({"seq": seq, "t": traj.t[lo:hi], "channels": {c: v[lo:hi] for c, v in traj.channels.items()},
                       "subaction": traj.subaction[lo:hi], "end": False})
        lo = hi
    chunks[-1]["end"] = True
    return chunks
