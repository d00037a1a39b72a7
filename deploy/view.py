"""``groundling view``: what a running stack sees and learns, in Rerun.

A Zenoh subscriber to one namespace's keys that logs, on the timeline ``situation`` (the order in
which situations were first seen):

* ``scene/cloud``: the camera's points, coloured by segment (``class_id`` 0 the rest of the scene,
  in the camera's colours, 1 the table, 2 + k object k, each in a colour of its own). The view
  computes the segments itself, from the same cloud, with the perception core perception runs
  (:class:`services.perception.pipeline.PerceptionPipeline`, default settings): the stack
  publishes no points, and the view's cost stays in the view.
* ``scene/objects/shape`` and ``scene/objects/color``: each object's points once the situation is
  clustered, ``class_id`` the object's own shape and colour percept (contract v2's ``objects`` in
  PerceptClusters; without it, a single-object scene's percepts); an annotation context names a
  percept by the word grounded in it, once there is one.
* ``scene/boxes``: the objects perception published on ``features/object`` (centroid, size).
* ``action/<channel>``: the joint channels, on the timeline ``action_time`` (seconds from the
  situation's first sample) beside ``situation``; ``action/subaction``: the teleoperator's
  subaction marks (where they change is a boundary), when the stream has them.
* ``situation/utterance`` and ``situation/percepts``: the instruction and the percepts of the
  situation (relabels are logged as they come).
* ``stats/words``, ``stats/grounded``, and with the truth (the demo's scenario) ``stats/correct``
  and ``stats/false``: series over situations, from ``grounding/updates``; ``lexicon``: the
  mappings as a table.

``--save FILE.rrd`` records without a display; ``--serve`` serves Rerun's web viewer; neither
spawns the desktop viewer (where one is installed). Rerun is an optional extra:
``pip install groundling[view]``.

The command is this module; the rest is split by job: :mod:`deploy.view_wire` (what is read from
the wire: subscribers, decoding, contract v2's per-object percepts), :mod:`deploy.view_entities`
(how each message is logged to Rerun: :class:`StackView`), :mod:`deploy.view_segments` (the
cloud's segments and their colours: arrays in, arrays out), :mod:`deploy.view_recording` (where
the recording goes, its layout). The names other commands use (the demo, ``replay-bag``) are
importable from here.
"""

from __future__ import annotations

import argparse
import logging
import time

import zenoh

from common import runtime
from common.keys import Keys
from deploy.view_entities import StackView, Truth
from deploy.view_recording import blueprint, open_recording
from deploy.view_segments import FIRST_OBJECT, OBJECT_COLORS, REST, TABLE, TABLE_COLOR, segment_colors
from deploy.view_wire import cluster_objects, object_percepts, subscribe

__all__ = ["FIRST_OBJECT", "OBJECT_COLORS", "REST", "StackView", "TABLE", "TABLE_COLOR", "Truth", "add_arguments",
           "blueprint", "cluster_objects", "object_percepts", "open_recording", "run", "segment_colors", "subscribe"]

log = logging.getLogger("groundling.view")


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    runtime.add_connection_arguments(parser)
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--save", default=None, metavar="FILE.rrd", help="record to a file, no display")
    out.add_argument("--serve", action="store_true", help="serve Rerun's web viewer")
    parser.add_argument("--no-segments", action="store_true",
                        help="do not segment the clouds in the view (saves a perception run per frame)")


def run(name: str, args: argparse.Namespace) -> int:
    runtime.configure_logging("view")
    try:
        rec = open_recording(args.save, args.serve)
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    stop = runtime.stop_on_signals(log)
    with zenoh.open(runtime.session_config(args)) as session:
        view = StackView(rec, segment=not args.no_segments)
        with subscribe(session, Keys(args.namespace), view):
            runtime.wait_for_stop(stop)
    rec.flush()
    time.sleep(0.1)
    return 0
