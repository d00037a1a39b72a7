"""The perception service: ``robot/cloud`` in, ``features/object`` out.

The Zenoh callback only copies the payload into a bounded queue (``queue_size`` clouds, default 8)
and returns, so the subscriber never stalls however slow a frame is. When the queue is full the
*oldest* waiting cloud is dropped, with a warning: a burst of a few clouds (one per situation, as
the simulator and ``groundling replay`` send them) is processed completely, while a sensor that
streams faster than the pipeline keeps the service on its newest frames instead of an ever growing
backlog. One worker thread decodes, validates, runs the pipeline, encodes and publishes. Each
situation is perceived from the pipeline's initial state, so its objects depend on its cloud alone.

Bad input never stops the service: an undecodable or invalid cloud (wrong dtype, ``width x height``
not matching the points, payload over the limit, ...) is logged as an error and dropped; a cloud
with no valid points or no table gives an ObjectFeatures with no objects and the plane
``[0, 0, 0, 0]``, so that downstream stages learn that the situation showed nothing.

A cloud larger than the per-frame point budget is downsampled before the pipeline sees it, with a
warning (:func:`within_point_budget`): an organized cloud keeps every k-th row and column (it stays
organized), an unorganized one every k-th point. The budget bounds the time one frame can take, so
a huge cloud (a misconfigured sensor, a hostile client) delays the next situations by seconds
instead of a minute, and their objects still reach clustering within its join wait.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import time

import numpy as np
import zenoh

from common.delivery import declare_publisher, declare_subscriber
from common.keys import Keys
from common.messages import ObjectFeature, ObjectFeatures, PointCloud
from common.messages import encode as encode_message
from common.runtime import Worker
from common.wire import ContractError, unpackb
from services.perception.pipeline import FrameResult, PerceptionPipeline

NO_PLANE = [0.0, 0.0, 0.0, 0.0]
#: Points of one frame the pipeline takes at most: a VGA depth image (640 x 480), what the robot's
#: RGB-D camera and the simulator give. An organized 4.37M-point cloud strided to it takes ~0.3 s.
MAX_POINTS = 640 * 480
#: Unorganized clouds take a smaller budget: without the image grid, segmentation estimates
#: normals by neighbour search over every voxel above the table, ~10x the cost per point (a
#: table scene of 271k points 2.8 s; 100k points of a plane and random clutter 4.3 s).
MAX_UNORGANIZED_POINTS = MAX_POINTS // 3


def decode_cloud(payload: bytes, max_bytes: int = PointCloud.max_bytes) -> PointCloud:
    """Decode and validate a PointCloud payload; raises ContractError naming the bad field."""
    return PointCloud.from_wire(unpackb(payload, max_bytes=max_bytes))


def features_message(cloud: PointCloud, result: FrameResult) -> ObjectFeatures:
    """The ObjectFeatures message of one processed cloud."""
    objects = [ObjectFeature(index=i, centroid=o.centroid.tolist(), extent=o.extent.tolist(),
                             n_points=o.n_points, shape=o.shape, color=o.color)
               for i, o in enumerate(result.objects)]
    plane = NO_PLANE if result.plane is None else [float(x) for x in result.plane]
    return ObjectFeatures(situation=cloud.situation, plane=plane, objects=objects, stamp=cloud.stamp)


def within_point_budget(cloud: PointCloud, max_points: int = MAX_POINTS,
                        max_unorganized: int = MAX_UNORGANIZED_POINTS) -> tuple[PointCloud, int]:
    """``cloud`` downsampled to the point budget, and the stride used (1: unchanged).

    An organized cloud (``height > 1``) keeps every k-th row and column, the smallest k that fits
    ``max_points``; an unorganized one every k-th point, the smallest k that fits ``max_unorganized``.
    The arrays are copies, so the payload the cloud was decoded from can be freed.
    """
    n = cloud.points.shape[0]
    if cloud.height > 1:
        if n <= max_points:
            return cloud, 1
        k = math.ceil(math.sqrt(n / max_points))
        while math.ceil(cloud.height / k) * math.ceil(cloud.width / k) > max_points:
            k += 1
        grid = (slice(None, None, k), slice(None, None, k))
        pts = np.ascontiguousarray(cloud.points.reshape(cloud.height, cloud.width, 3)[grid])
        cols = (None if cloud.colors is None
                else np.ascontiguousarray(cloud.colors.reshape(cloud.height, cloud.width, 3)[grid]))
        h, w = pts.shape[:2]
        return dataclasses.replace(cloud, points=pts.reshape(-1, 3), width=w, height=h,
                                   colors=None if cols is None else cols.reshape(-1, 3)), k
    if n <= max_unorganized:
        return cloud, 1
    k = math.ceil(n / max_unorganized)
    pts = np.ascontiguousarray(cloud.points[::k])
    cols = None if cloud.colors is None else np.ascontiguousarray(cloud.colors[::k])
    return dataclasses.replace(cloud, points=pts, width=pts.shape[0], height=1, colors=cols), k


def process_cloud(cloud: PointCloud, pipeline: PerceptionPipeline) -> tuple[ObjectFeatures, bytes]:
    """Run the pipeline on one decoded cloud and encode the result."""
    result = pipeline.process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.viewpoint)
    msg = features_message(cloud, result)
    return msg, encode_message(msg)


class PerceptionNode:
    """Wires a :class:`PerceptionPipeline` to Zenoh through a bounded drop-oldest queue.

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
    pipeline : PerceptionPipeline
    log : logging.Logger
    queue_size : int
        Clouds waiting at most; beyond, the oldest is dropped.
    max_bytes : int
        Largest cloud payload accepted.
    max_points : int
        Per-frame point budget of an organized cloud (:func:`within_point_budget`); an
        unorganized cloud's is a third of it.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, pipeline: PerceptionPipeline,
                 log: logging.Logger, queue_size: int = 8, max_bytes: int = PointCloud.max_bytes,
                 max_points: int = MAX_POINTS):
        self.keys, self.pipeline, self.log, self.max_bytes = keys, pipeline, log, max_bytes
        self.max_points = int(max_points)
        # Each situation starts from the pipeline's initial state (a copy of it), never from the
        # state the situation before left (its tracked table plane, its RANSAC generators' draws):
        # a situation's objects then depend on its own cloud alone, so a restarted service (a fresh
        # pipeline that gets the delivery cache's last clouds again), a later repeat of a situation,
        # clouds in another order and the offline experiment (a fresh pipeline per situation) give
        # the same features. Clouds of one situation in a row are still tracked.
        self._initial = copy.deepcopy(pipeline)
        self._spare: PerceptionPipeline | None = None  # the next situation's copy, made while idle
        self._situation: str | None = None
        self.publisher = declare_publisher(session, keys.object_features)
        # Bounded in count and in bytes (two of the largest payloads), the newest always kept.
        self.worker = Worker("perception-worker", self.handle, log, maxsize=max(1, int(queue_size)),
                             max_bytes=2 * max_bytes, overflow="drop_oldest", on_drop=self._dropped)
        # History on: a restarted service gets the clouds still in the publishers' caches again.
        self.subscriber = declare_subscriber(session, keys.cloud, self._on_cloud)

    def _on_cloud(self, sample: zenoh.Sample) -> None:
        if len(sample.payload) > self.max_bytes:  # refused now rather than queued as a copy
            self.log.error("dropped PointCloud on %s: payload: %d bytes exceeds the limit of %d", self.keys.cloud,
                           len(sample.payload), self.max_bytes)
            return
        self.worker.put(sample.payload.to_bytes())

    def _dropped(self, _payload: bytes) -> None:
        self.log.warning("queue full (%d clouds, %d bytes): dropped the oldest waiting cloud (%d so far)",
                         len(self.worker), self.worker.queued_bytes, self.worker.dropped)

    def handle(self, payload: bytes) -> ObjectFeatures | None:
        """Process one cloud payload and publish its features; None when the cloud was refused."""
        try:
            start = time.perf_counter()
            try:
                cloud = self._budgeted(decode_cloud(payload, self.max_bytes))
                del payload  # the budgeted cloud holds copies; the (possibly huge) payload can go
                msg, encoded = process_cloud(cloud, self._pipeline_for(cloud.situation))
            except ContractError as exc:
                self.log.error("dropped PointCloud on %s: %s", self.keys.cloud, exc)
                return None
            except ValueError as exc:
                self.log.error("dropped PointCloud: %s", exc)
                return None
            except Exception:  # one bad frame must not stop the service
                self.log.exception("PointCloud failed")
                return None
            if msg.plane == NO_PLANE:
                self.log.warning("situation %s: no table found, publishing no objects", msg.situation)
            self.publisher.put(encoded)
            self.log.info("situation %s: %d objects in %.0f ms", msg.situation, len(msg.objects),
                          1000 * (time.perf_counter() - start))
            return msg
        finally:
            if self._spare is None:
                # Copying the initial state takes about a millisecond: done here, after the
                # features are out, not between a cloud's arrival and its features.
                self._spare = copy.deepcopy(self._initial)

    def _budgeted(self, cloud: PointCloud) -> PointCloud:
        n = cloud.points.shape[0]
        small, k = within_point_budget(cloud, self.max_points, self.max_points // 3)
        if k > 1:
            self.log.warning("situation %s: %d points (%d x %d) over the per-frame budget of %d; every %d%s kept "
                             "(%d points)", cloud.situation, n, cloud.width, cloud.height,
                             self.max_points if cloud.height > 1 else self.max_points // 3, k,
                             " row and column" if cloud.height > 1 else "th point", small.points.shape[0])
        return small

    def _pipeline_for(self, situation: str) -> PerceptionPipeline:
        if situation != self._situation:
            self.pipeline = self._spare if self._spare is not None else copy.deepcopy(self._initial)
            self._spare = None
            self._situation = situation
        return self.pipeline

    def close(self) -> None:
        """Stop taking clouds, finish the one in progress, drop the rest."""
        self.subscriber.undeclare()
        self.worker.close(drain=False)
        self.publisher.undeclare()
