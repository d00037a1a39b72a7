"""The perception core's outputs do not move: segments, sizes, VFH and colour histograms of real and
simulated frames against those recorded from the reference code.

The experiment's cached features and figures, mOSD's F1 and the VFH-against-PCL figures all rest on
these outputs, so a change that makes perception faster must give them unchanged. The reference
(``tests/data/perception_golden.json``) holds, per frame (a fresh pipeline each: a cold frame),
the plane and per object the point count, a digest of its point indices (the segment labels), its
centroid, extent, VFH and colour histogram. Integers must be equal; floats within 1e-6 (a
different CPU's vector math may move the last bits of an arccos, never a descriptor by 1e-6).

Written from a tree with (run from that tree's root; the reference is the code the experiment's
features were computed with)::

    PYTHONPATH=. python tests/test_perception_golden.py --write tests/data/perception_golden.json
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "tests" / "data" / "perception_golden.json"
#: mOSD learn scenes: boxes, stacked boxes, occluded objects, cylinders.
MOSD_SCENES = (0, 20, 28, 36)
#: Simulated scenario (seed 0) situations: a toy car, a cup with its handle, others.
SIM_SITUATIONS = (0, 40, 94)
TOLERANCE = 1e-6
#: The simulated frames' points come from Open3D's ray casting (Embree), whose last bits depend on
#: the CPU's vector instructions (on an AMD EPYC with AVX2 the same frame's table plane is 7e-10
#: from the reference, written on another machine, while the real frames, read from files, give
#: theirs): a point at a bin's edge can then fall into the next bin. Their histograms may differ
#: by two points' weight in a bin (an object's VFH has 1 000-2 000 points; measured: 0.0007 and
#: 0.00045, one point each); a change of the descriptor moves many bins by more.
SIM_HISTOGRAM_TOLERANCE = 2e-3


def perceive(points, colors, width, height, viewpoint) -> dict:
    """The outputs of one cold frame as plain JSON values."""
    from services.perception.pipeline import PerceptionPipeline

    result = PerceptionPipeline().process(points, colors, width, height, viewpoint)
    return {
        "plane": None if result.plane is None else [float(v) for v in result.plane],
        "objects": [{
            "n_points": int(o.n_points),
            "indices": hashlib.sha256(np.asarray(o.indices, dtype=np.int64).tobytes()).hexdigest(),
            "centroid": [float(v) for v in o.centroid],
            "extent": [float(v) for v in o.extent],
            "shape": [float(v) for v in o.shape],
            "color": [float(v) for v in o.color],
        } for o in result.objects],
    }


def mosd_frame(data: Path, scene: int) -> dict:
    from services.perception.pcd import read_pcd

    c = read_pcd(data / "mosd-learn" / f"learn{scene}.pcd")
    return perceive(c.points, c.colors, c.width, c.height, c.origin)


def sim_frame(index: int) -> dict:
    from common.messages import PointCloud, decode, encode
    from services.simulator.scenario import Scenario

    sit = Scenario(0)[index]
    c = decode(PointCloud, encode(sit.cloud_message(sit.frame())))
    return perceive(c.points, c.colors, c.width, c.height, c.viewpoint)


def assert_same(got: dict, want: dict, name: str, histogram_tolerance: float = TOLERANCE) -> None:
    assert (got["plane"] is None) == (want["plane"] is None), name
    if want["plane"] is not None:
        assert np.allclose(got["plane"], want["plane"], rtol=0, atol=TOLERANCE), name
    assert len(got["objects"]) == len(want["objects"]), f"{name}: objects"
    for k, (g, w) in enumerate(zip(got["objects"], want["objects"])):
        assert g["n_points"] == w["n_points"], f"{name} object {k}: n_points"
        assert g["indices"] == w["indices"], f"{name} object {k}: its points (segment labels)"
        for field in ("centroid", "extent", "shape", "color"):
            diff = np.max(np.abs(np.subtract(g[field], w[field])))
            tolerance = histogram_tolerance if field in ("shape", "color") else TOLERANCE
            assert diff <= tolerance, f"{name} object {k}: {field} differs by {diff:.3g}"


@pytest.fixture(scope="module")
def golden() -> dict:
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("index", SIM_SITUATIONS)
def test_simulated_frames_give_the_reference_outputs(golden, index) -> None:
    assert_same(sim_frame(index), golden[f"sim0-{index:03d}"], f"sim0-{index:03d}", SIM_HISTOGRAM_TOLERANCE)


@pytest.mark.parametrize("scene", MOSD_SCENES)
def test_real_frames_give_the_reference_outputs(golden, shared_data, scene) -> None:
    assert_same(mosd_frame(shared_data, scene), golden[f"learn{scene}"], f"learn{scene}")


def test_the_reference_has_objects_to_compare(golden) -> None:
    # A reference of empty frames would let any change pass.
    assert sum(len(f["objects"]) for f in golden.values()) >= 12


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] != "--write":
        print(__doc__)
        return 2
    data = REPO.parent / "shared" / "data"
    frames = {f"learn{s}": mosd_frame(data, s) for s in MOSD_SCENES}
    frames.update({f"sim0-{i:03d}": sim_frame(i) for i in SIM_SITUATIONS})
    out = Path(argv[1])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(frames, indent=None, separators=(",", ":")) + "\n")
    print(f"{out}: {len(frames)} frames, {sum(len(f['objects']) for f in frames.values())} objects")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path.cwd()))
    sys.exit(main(sys.argv[1:]))
