"""Where the view's recording goes (a file, Rerun's web viewer, the desktop viewer) and its
layout (the default blueprint)."""

from __future__ import annotations

import logging

log = logging.getLogger("groundling.view")


def rerun_sdk():
    """The ``rerun`` module; RuntimeError naming the extra to install when it is missing."""
    try:
        import rerun as rr
    except ImportError as exc:  # the optional extra is not installed
        raise RuntimeError("the view needs Rerun: pip install 'groundling[view]' (rerun-sdk)") from exc
    return rr


def blueprint(eye=None, objects_eye=None):
    """The view's layout: the cloud by segment in front (with the published boxes), the objects by
    shape and by colour percept beside it (each in a view of its own, as their points are the
    cloud's), and the series, the log of utterances and percepts, and the lexicon on the right.

    Parameters
    ----------
    eye, objects_eye : rerun.blueprint.archetypes.EyeControls3D, optional
        Where the cloud's 3D view and the objects' look from (the viewer's own choice when None).
    """
    import rerun.blueprint as rrb

    def scene(name: str, entity: str, at):
        return rrb.Spatial3DView(origin="/scene", contents=[entity, "/scene/boxes"], name=name, eye_controls=at)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(scene("cloud by segment", "/scene/cloud", eye),
                         rrb.Horizontal(scene("objects by shape percept", "/scene/objects/shape", objects_eye),
                                        scene("objects by colour percept", "/scene/objects/color", objects_eye)),
                         row_shares=[2, 1]),
            rrb.Vertical(rrb.TimeSeriesView(origin="/stats", name="words"),
                         rrb.TimeSeriesView(origin="/action", name="joints"),
                         rrb.TextLogView(origin="/situation", name="utterances and percepts"),
                         rrb.TextDocumentView(origin="/lexicon", name="lexicon")),
            column_shares=[3, 2]),
        collapse_panels=True)


def open_recording(save: str | None = None, serve: bool = False, name: str = "groundling"):
    """A Rerun recording writing to ``save``, serving the web viewer, or to a spawned viewer;
    :func:`blueprint` is its default layout (a viewer's own layout, where it has one, stays)."""
    rr = rerun_sdk()
    rec = rr.RecordingStream(name)
    if save:
        rec.save(save)
    elif serve:
        url = rec.serve_grpc()
        rr.serve_web_viewer(connect_to=url)
        log.warning("Rerun's web viewer is served (open the address above in a browser)")
    else:
        try:
            rec.spawn()
        except Exception as exc:
            raise RuntimeError(f"could not spawn Rerun's viewer ({exc}); use --save FILE.rrd or --serve") from exc
    rr.send_blueprint(blueprint(), make_active=False, make_default=True, recording=rec)
    return rec
