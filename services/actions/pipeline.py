"""The actions stage end to end, without Zenoh: a raw joint stream in, the paper's feature out.

Steps: map the robot's channel names to the contract's (:mod:`.channels`), repair dropped samples
(NaN) by interpolation in time, split into subactions (:mod:`.subactions`) and build the 6 x 5
matrix (:mod:`.features`). The service (:mod:`.node`) and offline runs (the experiment) both call
:meth:`ActionPipeline.run`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from services.actions.assembly import check_lengths, repair_gaps
from services.actions.channels import CONTRACT_CHANNELS, ChannelMap
from services.actions.features import ActionFeature, extract
from services.actions.subactions import SegmentationParams


@dataclass
class PipelineResult:
    """An action feature and what was odd about the stream it came from (for the log)."""

    feature: ActionFeature
    notes: list[str] = field(default_factory=list)


class ActionPipeline:
    """From a joint stream to the paper's action feature.

    Parameters
    ----------
    channel_map : ChannelMap, optional
        Robot joint names -> contract channels; the identity when None.
    params : SegmentationParams, optional
        The automatic split's thresholds.
    use_marks : bool
        Split by the teleoperator's marks when the stream has them (the default); False always
        splits automatically.
    max_nan_fraction : float
        A channel with more dropped samples than this fraction is unusable (the action is
        refused); fewer are interpolated.
    min_samples : int
        Streams shorter than this are refused.
    """

    def __init__(self, channel_map: ChannelMap | None = None, params: SegmentationParams | None = None,
                 use_marks: bool = True, max_nan_fraction: float = 0.2, min_samples: int = 5):
        self.channel_map = channel_map or ChannelMap()
        self.params = params or SegmentationParams()
        self.use_marks = use_marks
        self.max_nan_fraction = float(max_nan_fraction)
        self.min_samples = int(min_samples)

    def run(self, t: np.ndarray, channels: Mapping[str, np.ndarray], marks: np.ndarray | None = None) -> PipelineResult:
        """The feature of one action.

        Parameters
        ----------
        t : ndarray of shape (T,)
            Strictly increasing sample times, s.
        channels : mapping of str -> ndarray of shape (T,)
            The stream's channels under the robot's names (NaN for dropped samples).
        marks : ndarray of shape (T,), int, optional
            The teleoperator's subaction marks.

        Returns
        -------
        PipelineResult

        Raises
        ------
        ValueError
            The stream cannot give a feature: too short, a channel missing or mostly NaN,
            lengths that do not match, time not increasing.
        """
        t = np.asarray(t, dtype=np.float64)
        if t.ndim != 1 or t.size < self.min_samples:
            raise ValueError(f"stream too short: {t.size} samples (need {self.min_samples})")
        if not np.isfinite(t).all() or np.any(np.diff(t) <= 0):
            raise ValueError("t must be finite and strictly increasing")
        check_lengths(t, channels, marks)
        notes = []
        # NaN are repaired on the source channels, before derivations (a rate of a NaN is NaN).
        sources = self.channel_map.sources()
        missing = sorted({s for s in sources.values() if s not in channels})
        if missing:
            raise ValueError(f"channel(s) {missing} missing from the stream "
                             f"(needed for {[c for c, s in sources.items() if s in missing]})")
        clean = {}
        for contract_name in CONTRACT_CHANNELS:
            src = sources[contract_name]
            if src in clean:
                continue
            x = np.asarray(channels[src], dtype=np.float64)
            bad = int((~np.isfinite(x)).sum())
            n_inf = int(np.isinf(x).sum())
            what = " and ".join(f"{k} {name}" for k, name in ((bad - n_inf, "NaN"), (n_inf, "infinite")) if k)
            if bad > self.max_nan_fraction * x.size:
                raise ValueError(f"channel {src!r}: {what} of {x.size} samples "
                                 f"(more than {self.max_nan_fraction:.0%} not finite)")
            if bad:
                spec = self.channel_map.specs.get(contract_name)
                binary = contract_name == "gripper_closing" and (spec is None or spec.derive == "none")
                x, _ = repair_gaps(t, x, binary=binary)
                notes.append(f"{what} samples of {src!r} interpolated")
            clean[src] = x
        mapped = self.channel_map.apply(t, clean)
        feature = extract(t, mapped, None if marks is None else np.asarray(marks), self.params, self.use_marks)
        if feature.n_subactions > 6:
            notes.append(f"{feature.n_subactions} subactions found; the shortest adjacent ones merged to 6")
        return PipelineResult(feature=feature, notes=notes)
