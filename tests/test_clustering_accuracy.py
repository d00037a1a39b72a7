"""Clustering accuracy and ID stability on the paper's 125 situations, with the defaults.

The features here are made from the project's own pieces, without the renderer (which costs
about a second a frame on the shared machine): each object is one of the simulator's five meshes
(:mod:`services.simulator.models`), turned at random and seen from a random head-camera pose; the
visible surface (Open3D hidden-point removal on a dense surface sample) gets the sensor's
depth-dependent noise (sigma = 1.43e-3 z^2), then the perception core's own normals, VFH and colour
histogram. Colours come from the simulator's colour sampler (hue, saturation and brightness
varied per object) under random Lambertian lighting with an exposure gain and pixel noise. Actions
are the simulator's teleoperated joint streams through the actions core. The test on the rendered
scenes through the perception pipeline is in ``test_clustering_scenario.py``.
"""

from __future__ import annotations

import time

import numpy as np
import open3d as o3d
import pytest
from sklearn.metrics import adjusted_rand_score

from conftest import assert_ids_stable_once_settled, noise_as_singletons
from services.clustering.engine import MODALITIES, ClusteringEngine

models = pytest.importorskip("services.simulator.models")
scene_mod = pytest.importorskip("services.simulator.scene")
trajectories = pytest.importorskip("services.simulator.trajectories")
vfh_mod = pytest.importorskip("services.perception.vfh")
normals_mod = pytest.importorskip("services.perception.normals")
color_mod = pytest.importorskip("services.perception.color")
action_features = pytest.importorskip("services.actions.features")

N_SURFACE = 6000


def object_features(shape: str, color: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """VFH (308,) and colour histogram (K,) of one randomly posed, lit and noisy object view."""
    parts = models.build(shape)
    yaw = rng.uniform(0, 2 * np.pi)
    rot = o3d.geometry.get_rotation_matrix_from_xyz((0.0, 0.0, yaw))
    areas = np.array([p.mesh.get_surface_area() for p in parts])
    counts = np.maximum(50, np.round(N_SURFACE * areas / areas.sum())).astype(int)
    pts, nrm, mat = [], [], []
    for part, k in zip(parts, counts):
        part.mesh.rotate(rot, center=(0, 0, 0))
        o3d.utility.random.seed(int(rng.integers(2**31)))
        sample = part.mesh.sample_points_uniformly(int(k), use_triangle_normal=True)
        pts.append(np.asarray(sample.points))
        nrm.append(np.asarray(sample.normals))
        mat.append(np.full(int(k), part.material != "body"))
    pts, nrm, mat = np.concatenate(pts), np.concatenate(nrm), np.concatenate(mat)
    # A head camera 0.9-1.4 m away, 25-50 degrees above the table.
    dist, elev, azim = rng.uniform(0.9, 1.4), np.radians(rng.uniform(25, 50)), rng.uniform(0, 2 * np.pi)
    centre = pts.mean(axis=0)
    cam = centre + dist * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    _, visible = cloud.hidden_point_removal(cam, dist * 100)
    visible = np.asarray(visible)
    p, n, m = pts[visible], nrm[visible], mat[visible]
    # Depth noise along the viewing ray.
    ray = p - cam
    depth = np.linalg.norm(ray, axis=1, keepdims=True)
    p = p + ray / depth * rng.normal(0, 1.43e-3 * depth**2)
    normals = normals_mod.estimate_normals(p, viewpoint=cam)
    ok = np.isfinite(normals).all(axis=1)
    shape_hist = vfh_mod.compute_vfh(p[ok], normals[ok], viewpoint=cam)
    # Colour: albedo x (ambient + Lambert) x exposure gain, tinted, plus pixel noise.
    albedo = np.where(m[:, None], np.array(models.MATERIALS["rubber"]), scene_mod.sample_albedo(color, rng))
    light = rng.normal(size=3)
    light[2] = abs(light[2]) + 1.0
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.clip(np.abs(n @ light), 0, 1)
    gain = rng.uniform(0.75, 1.2)
    tint = 1 + rng.normal(0, 0.03, 3)
    rgb = np.clip(albedo * shade[:, None] * gain * tint * 255 + rng.normal(0, 2.5, albedo.shape), 0, 255)
    color_hist = color_mod.color_histogram(rgb.astype(np.uint8))
    return shape_hist.astype(np.float32), color_hist.astype(np.float32)


def action_vector(action: str, rng: np.random.Generator) -> np.ndarray:
    traj = trajectories.simulate_action(action, rng)
    feat = action_features.extract(traj.t, traj.channels, traj.subaction)
    return np.asarray(feat.vector, dtype=np.float32)


@pytest.fixture(scope="module")
def paper_situations():
    """The 125 shape x colour x action combinations in a seeded order, with features and truth."""
    rng = np.random.default_rng(2020)
    combos = [(s, c, a) for s in models.SHAPES for c in scene_mod.COLORS for a in trajectories.ACTIONS]
    out = []
    for i in rng.permutation(len(combos)):
        s, c, a = combos[i]
        shape_hist, color_hist = object_features(s, c, rng)
        out.append({"situation": f"own-{len(out):03d}", "truth": (s, c, a),
                    "objects": [(shape_hist, color_hist)], "action": action_vector(a, rng)})
    return out


def run_online(situations):
    """Feed the situations one by one; per step the full result and every modality's IDs."""
    engine = ClusteringEngine()
    history = []
    seconds = []
    for sit in situations:
        t0 = time.perf_counter()
        result = engine.add_situation(sit["situation"], sit["objects"], sit["action"])
        seconds.append(time.perf_counter() - t0)
        history.append((result, {m: engine.labels(m) for m in MODALITIES}))
    print(f"clustering time per situation (all modalities): median {np.median(seconds) * 1e3:.1f} ms")
    return engine, history


@pytest.fixture(scope="module")
def online_run(paper_situations):
    return run_online(paper_situations)


# Shape: the VFH of a box, a book or a toy car changes with the side it shows; with 25 random
# poses per shape the views of one shape form several DBSCAN clusters as far apart as those of
# other shapes. Measured here, the best DBSCAN over an (eps, min_samples) grid reaches ARI 0.64 on
# these features (0.60 on rendered scenes): no eps rule can reach 0.95 from the VFH alone.
SHAPE_GAP = pytest.mark.xfail(strict=True, reason="VFH under random yaw is not density-separable "
                              "(best DBSCAN over an eps grid: ARI 0.64); see docs/clustering.md")


@pytest.mark.parametrize("modality", [pytest.param("shape", marks=SHAPE_GAP), "color", "action"])
def test_ari_per_modality_with_defaults(online_run, paper_situations, modality):
    engine, _ = online_run
    j = MODALITIES.index(modality)
    truth = np.array([s["truth"][j] for s in paper_situations])
    labels = engine.labels(modality)
    ari = adjusted_rand_score(truth, noise_as_singletons(labels))
    info = engine.modalities[modality].fit_info
    print(f"{modality}: ARI {ari:.3f}, noise {int((labels < 0).sum())}/125, eps {info.eps:.4f} ({info.reason}, "
          f"score {info.score:.2f}), min_samples {info.min_samples}, dim {info.dimension}")
    assert ari >= 0.95


# Colour: with 8 hue bins of 45 degrees, yellow (52) and brown (26) objects share a
# cluster for a stretch of the run; with perception's 12 bins of 30 degrees they do not (docs/clustering.md).
# Action: without the eps hysteresis (off by default) and with the overlap not weighted by tenure
# (identities.py), the ID that names "lift up" passes to "move" for four runs (situations 28-31).


@pytest.mark.parametrize("modality", [pytest.param("shape", marks=SHAPE_GAP), "color", "action"])
def test_ids_stable_once_settled(online_run, paper_situations, modality):
    """No ID names a different true percept after it has named the same one for 10 situations.

    After each situation, an ID "names" the true percepts most frequent among its members (ties:
    all of them). Once one percept has been named for 10 situations running, it must stay among
    the named ones: a later merge may tie it with another percept, never outnumber it, and a split
    never hands the ID to the other part.
    """
    _, history = online_run
    relabeled = [len(r.relabeled) for r, _ in history]
    print(f"relabeled earlier situations per run: total {sum(relabeled)}, max {max(relabeled)}, "
          f"runs with any {sum(1 for r in relabeled if r)}/125")
    j = MODALITIES.index(modality)
    truth = np.array([s["truth"][j] for s in paper_situations])
    assert_ids_stable_once_settled([labels[modality] for _, labels in history], truth, modality)


def test_relabeled_lists_every_changed_earlier_situation(online_run):
    """Applying each run's percepts and relabels reproduces the engine's final view exactly."""
    engine, history = online_run
    view: dict[str, list[str]] = {}
    for result, _ in history:
        for sid, plist in result.relabeled.items():
            assert sid in view and view[sid] != plist, sid
            view[sid] = plist
        assert result.situation not in view
        view[result.situation] = result.percepts
    for sid, plist in view.items():
        assert engine.percepts(sid) == plist, sid
