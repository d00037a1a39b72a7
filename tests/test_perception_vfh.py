"""VFH: pcl_compat against PCL 1.13's pcl_vfh_estimation on real objects; properties of the default."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.perception.normals import estimate_normals
from services.perception.pcd import PcdCloud, read_pcd, write_pcd
from services.perception.vfh import (N_BINS_ANGLE, VFH_BLOCKS, VFH_SIZE, _libm_acosf, _libm_atan2f,
                                     _pcl_atan2_bin_index, _pcl_bin_index, _pcl_swap, compute_vfh)

REPO = Path(__file__).resolve().parents[1]


def _find_pcl_tool(name: str) -> str:
    """The PCL tool's path; installs Debian's pcl-tools when root and GROUNDLING_INSTALL_PCL=1, else skips."""
    path = shutil.which(name)
    if path is None and os.geteuid() == 0 and os.environ.get("GROUNDLING_INSTALL_PCL") == "1":
        subprocess.run(["apt-get", "install", "-y", "--no-install-recommends", "pcl-tools"],
                       capture_output=True, timeout=600)
        path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} not found: install Debian's pcl-tools (PCL 1.13), or run as root with "
                    "GROUNDLING_INSTALL_PCL=1 to let the test install it")
    return path


@pytest.fixture(scope="module")
def pcl_vfh() -> str:
    return _find_pcl_tool("pcl_vfh_estimation")


def _pcl_vfh_of(tool: str, points: np.ndarray, normals: np.ndarray, tmp: Path) -> np.ndarray:
    src, out = tmp / "object.pcd", tmp / "vfh.pcd"
    # binary keeps the exact float32 values the tool is to read.
    write_pcd(src, PcdCloud(points=points, normals=normals), "binary")
    subprocess.run([tool, str(src), str(out)], check=True, capture_output=True, timeout=60)
    vfh = read_pcd(out).fields["vfh"]
    assert vfh.shape == (1, VFH_SIZE)
    return vfh[0]


def _mosd_objects(shared_data: Path, scenes) -> list[tuple[str, np.ndarray]]:
    """Every labelled object of the given mOSD scenes (label // 10 >= 2), invalid points dropped."""
    objects = []
    for s in scenes:
        cloud = read_pcd(shared_data / "mosd-learn" / f"learn{s}.pcd")
        label = cloud.fields["label"] // 10
        valid = np.isfinite(cloud.points).all(axis=1)
        for obj in np.unique(label[label >= 2]):
            objects.append((f"learn{s}/object{obj}", cloud.points[valid & (label == obj)]))
    return objects


# Boxes, stacked boxes, occluded objects, cylinders: one or two scenes of each kind; in 34, one f1
# value of object 3 lies on a bin edge, where numpy's AVX-512 float32 atan2 and glibc's disagree.
SCENES = (0, 9, 18, 23, 27, 31, 34, 35, 40, 44)


def test_pcl_compat_matches_pcl_on_real_objects(shared_data: Path, pcl_vfh: str, tmp_path: Path) -> None:
    objects = _mosd_objects(shared_data, SCENES)
    milk = read_pcd(shared_data / "pcl" / "milk.pcd").points
    objects.append(("milk.pcd", milk[np.isfinite(milk).all(axis=1)]))
    assert len(objects) >= 20
    worst = {}
    for name, points in objects:
        normals = estimate_normals(points, (0, 0, 0))
        ok = np.isfinite(normals).all(axis=1)
        points, normals = points[ok], normals[ok]
        ref = _pcl_vfh_of(pcl_vfh, points, normals, tmp_path)
        ours = compute_vfh(points, normals, pcl_compat=True)
        assert ours.dtype == np.float32 and ours.shape == (VFH_SIZE,)
        worst[name] = float(np.abs(ours - ref).max())
        assert worst[name] <= 1e-4, (name, len(points), int(np.argmax(np.abs(ours - ref))))
        # The quirks are really there: no distance block, f2/f3 only in bins 15-29.
        assert not ref[135:180].any()
        assert not ref[45:60].any() and not ref[75:90].any()
        assert ref[180:].sum() == pytest.approx(100.0, abs=0.01)   # 100/N per point, float sums


def test_pcl_compat_matches_pcl_with_pcl_normals_and_invalid_values(shared_data: Path, pcl_vfh: str,
                                                                    tmp_path: Path) -> None:
    """Normals from pcl_normal_estimation (NaN where a radius holds too few points) and NaN points."""
    normal_tool = _find_pcl_tool("pcl_normal_estimation")
    cloud = read_pcd(shared_data / "mosd-learn" / "learn30.pcd")
    label = cloud.fields["label"] // 10
    for radius in ("0.004", "0.015"):
        points = cloud.points[np.isfinite(cloud.points).all(axis=1) & (label == 2)]
        src, with_normals, out = tmp_path / "xyz.pcd", tmp_path / "xyzn.pcd", tmp_path / "vfh.pcd"
        write_pcd(src, PcdCloud(points=points), "binary")
        subprocess.run([normal_tool, str(src), str(with_normals), "-radius", radius],
                       check=True, capture_output=True, timeout=60)
        obj = read_pcd(with_normals)
        pts, nrm = obj.points.copy(), obj.normals.copy()
        if radius == "0.004":
            assert np.isnan(nrm).any(), "expected some NaN normals at a 4 mm radius"
        else:
            pts[[5, 77]] = np.nan   # invalid points, as an organized cut would keep
        ref = _pcl_vfh_of(pcl_vfh, pts, nrm, tmp_path)
        ours = compute_vfh(pts, nrm, pcl_compat=True)
        assert np.abs(ours - ref).max() <= 1e-4, (radius, int(np.argmax(np.abs(ours - ref))))


def test_cli_vfh_json_matches_tool(shared_data: Path, pcl_vfh: str, tmp_path: Path) -> None:
    name, points = _mosd_objects(shared_data, (5,))[0]
    normals = estimate_normals(points, (0, 0, 0))
    path = tmp_path / "object.pcd"
    write_pcd(path, PcdCloud(points=points, normals=normals), "binary_compressed")
    ref = _pcl_vfh_of(pcl_vfh, points, normals, tmp_path)
    res = subprocess.run([sys.executable, "-m", "deploy.cli", "vfh", str(path), "--pcl-compat", "--json"],
                         cwd=REPO, capture_output=True, text=True, timeout=120, check=True)
    vfh = np.array(json.loads(res.stdout)["vfh"], dtype=np.float32)
    assert vfh.shape == (VFH_SIZE,)
    assert np.abs(vfh - ref).max() <= 1e-4
    # Without normals in the file the command estimates them; default mode sums to 5.
    write_pcd(path, PcdCloud(points=points), "binary")
    res = subprocess.run([sys.executable, "-m", "deploy.cli", "vfh", str(path), "--json"],
                         cwd=REPO, capture_output=True, text=True, timeout=120, check=True)
    assert sum(json.loads(res.stdout)["vfh"]) == pytest.approx(5.0, abs=1e-4)


def test_pcl_compat_f1_near_bin_edges_takes_glibcs_side() -> None:
    """f1 values within a few ulp of a bin edge are binned as glibc's atan2f (PCL's) bins them."""
    # The pair of learn34/object3 (point 4346) that lands in bin 21 with numpy's AVX-512 atan2.
    y = np.array([0xBD388F87], np.uint32).view(np.float32)
    x = np.array([0x3F24F585], np.uint32).view(np.float32)
    f, idx = _pcl_atan2_bin_index(y, x, N_BINS_ANGLE)
    assert f[0] == _libm_atan2f(y, x)[0] and idx[0] == 22
    rng = np.random.default_rng(0)
    edges = -np.pi + 2 * np.pi / N_BINS_ANGLE * rng.integers(1, N_BINS_ANGLE, 100_000)
    theta = edges + rng.uniform(-3e-7, 3e-7, edges.size)
    r = rng.uniform(0.05, 1.0, edges.size)
    y, x = (r * np.sin(theta)).astype(np.float32), (r * np.cos(theta)).astype(np.float32)
    _, idx = _pcl_atan2_bin_index(y, x, N_BINS_ANGLE)
    np.testing.assert_array_equal(idx, _pcl_bin_index(_libm_atan2f(y, x), N_BINS_ANGLE))


def test_pcl_compat_swap_near_ties_follows_glibc() -> None:
    """The pair swap compares acosf values as glibc computes them, also where they nearly tie."""
    rng = np.random.default_rng(1)
    a1 = rng.uniform(-1, 1, 100_000).astype(np.float32)
    steps = rng.integers(-6, 7, a1.size).astype(np.float32)
    a2 = (np.abs(a1) + steps * np.spacing(np.abs(a1))).clip(0, 1).astype(np.float32)
    a2 *= np.where(rng.random(a1.size) < 0.5, -1, 1).astype(np.float32)
    expected = _libm_acosf(np.abs(a1)) > _libm_acosf(np.abs(a2))
    np.testing.assert_array_equal(_pcl_swap(a1, a2), expected)


# --------------------------------------------------------------------------- default (published) VFH

def _visible_shape(kind: str, n: int = 4000, seed: int = 0, center=(0.15, 0.1, 0.7)):
    """Points and outward normals of a shape's surface, the half seen from the origin kept."""
    rng = np.random.default_rng(seed)
    if kind == "sphere":
        d = rng.normal(size=(n * 3, 3))
        nrm = d / np.linalg.norm(d, axis=1, keepdims=True)
        pts = 0.05 * nrm
    elif kind == "cylinder":       # axis along y (upright in camera coordinates), radius 4 cm
        a = rng.uniform(0, 2 * np.pi, n * 3)
        nrm = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], axis=1)
        pts = 0.04 * nrm + np.stack([np.zeros_like(a), rng.uniform(-0.08, 0.08, a.size), np.zeros_like(a)], 1)
    elif kind == "box":            # 10 x 16 x 6 cm
        half = np.array([0.05, 0.08, 0.03])
        face = rng.integers(0, 6, n * 3)
        axis, sign = face // 2, np.where(face % 2, 1.0, -1.0)
        pts = rng.uniform(-1, 1, (n * 3, 3)) * half
        pts[np.arange(pts.shape[0]), axis] = sign * half[axis]
        nrm = np.zeros_like(pts)
        nrm[np.arange(pts.shape[0]), axis] = sign
    else:
        raise ValueError(kind)
    pts = pts + np.asarray(center)
    visible = np.einsum("ij,ij->i", nrm, -pts) > 0
    return pts[visible][:n], nrm[visible][:n]


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_default_blocks_are_distributions() -> None:
    for kind in ("box", "cylinder"):
        pts, nrm = _visible_shape(kind)
        vfh = compute_vfh(pts, nrm)
        assert vfh.dtype == np.float32 and vfh.shape == (VFH_SIZE,)
        assert (vfh >= 0).all()
        for name, sl in VFH_BLOCKS.items():
            assert vfh[sl].sum() == pytest.approx(1.0, abs=1e-5), (kind, name)
        assert (vfh[VFH_BLOCKS["f4_distance"]] > 0).sum() > 10
    # Unlike PCL's binning, alpha and phi use their whole [-1, 1] range: on a
    # cylinder both spread beyond the 15 middle bins that PCL confines them to.
    for block in ("f2_alpha", "f3_phi"):
        h = vfh[VFH_BLOCKS[block]]
        assert h[:15].sum() + h[30:].sum() > 0.2, block


def test_default_invariances() -> None:
    pts, nrm = _visible_shape("cylinder", seed=1)
    vp = np.zeros(3)
    ref = compute_vfh(pts, nrm, vp)
    perm = np.random.default_rng(2).permutation(len(pts))
    np.testing.assert_allclose(compute_vfh(pts[perm], nrm[perm], vp), ref, atol=1e-6)

    def close(other):  # a few points may cross a bin edge through rounding: <= 0.2 % of the mass
        return np.abs(other - ref).sum() < 5 * 0.002

    t = np.array([0.3, -1.2, 2.0])
    assert close(compute_vfh(pts + t, nrm, vp + t))
    rot = _rotation(3)
    assert close(compute_vfh(pts @ rot.T, nrm @ rot.T, rot @ vp))
    assert close(compute_vfh(2.5 * pts, nrm, 2.5 * vp))           # scale about the sensor
    # Normals of any length give the same descriptor.
    assert close(compute_vfh(pts, nrm * np.random.default_rng(4).uniform(0.5, 2, (len(nrm), 1)), vp))


def test_default_is_sensitive_to_shape_and_view() -> None:
    descriptors = {k: compute_vfh(*_visible_shape(k, seed=10)) for k in ("sphere", "cylinder", "box")}
    resampled = {k: compute_vfh(*_visible_shape(k, seed=11)) for k in descriptors}
    for k in descriptors:
        same = np.abs(descriptors[k] - resampled[k]).sum()
        for other in descriptors:
            if other != k:
                # Another shape is much farther than another sampling of the same shape.
                assert np.abs(descriptors[k] - descriptors[other]).sum() > 4 * same, (k, other)
    # The viewpoint block changes when the object is seen from the side, not head on.
    pts, nrm = _visible_shape("box", seed=5)
    head_on = compute_vfh(pts, nrm, (0, 0, 0))
    side = compute_vfh(pts, nrm, (1.0, 0, 0.8))
    vp = VFH_BLOCKS["viewpoint"]
    assert np.abs(head_on[vp] - side[vp]).sum() > 0.5
    np.testing.assert_allclose(head_on[:180], side[:180], atol=1e-6)


def test_default_skips_invalid_rows_and_rejects_bad_input() -> None:
    pts, nrm = _visible_shape("sphere", n=500)
    ref = compute_vfh(pts, nrm)
    bad_p, bad_n = pts.copy(), nrm.copy()
    extra_p = np.vstack([bad_p, [[np.nan, 0, 0], [0.1, 0.1, 0.9]]])
    extra_n = np.vstack([bad_n, [[0, 0, 1], [np.nan, np.nan, np.nan]]])
    np.testing.assert_allclose(compute_vfh(extra_p, extra_n), ref, atol=1e-6)
    with pytest.raises(ValueError):
        compute_vfh(pts[:1], nrm[:1])
    with pytest.raises(ValueError):
        compute_vfh(pts, nrm[:-1])
    with pytest.raises(ValueError):
        compute_vfh(pts[:, :2], nrm[:, :2])
    with pytest.raises(ValueError):
        compute_vfh(pts[:1], nrm[:1], pcl_compat=True)
