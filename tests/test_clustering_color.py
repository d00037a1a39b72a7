"""Colour percepts whose saturation straddles one of perception's hard saturation bin edges."""

from __future__ import annotations

import colorsys

import numpy as np
from sklearn.metrics import adjusted_rand_score

from services.clustering.embedding import COLOR_GRID, share_saturation
from services.clustering.engine import COLOR, default_configs
from services.clustering.modality import ModalityClusterer
from services.perception.color import N_BINS, N_GREY, N_HUE, N_SAT, color_histogram

# Hue (degrees), saturation, value of the five colours, as the simulator draws them.
BASE = {"yellow": (52.0, 0.85, 0.92), "pink": (328.0, 0.42, 0.95), "brown": (26.0, 0.72, 0.42),
        "red": (358.0, 0.88, 0.78), "white": (40.0, 0.05, 0.93)}


def pixels(rng, hsv, n=400):
    """uint8 RGB of an object of albedo ``hsv`` under Lambertian shade, an exposure gain and noise."""
    albedo = np.array(colorsys.hsv_to_rgb(hsv[0] / 360.0, hsv[1], hsv[2]))
    shade = rng.uniform(0.4, 1.0, (n, 1)) * rng.uniform(0.8, 1.1)
    rgb = albedo * shade * 255.0 + rng.normal(0.0, 2.5, (n, 3))
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8)


def objects(rng):
    """25 histograms per colour; the pinks' saturations spread evenly over 0.37-0.50, across the
    saturation edge at 0.467 (on scenario seed 123 the pink albedos' 0.37-0.47 put 5 of 25
    objects' pixels mostly above it)."""
    hists, truth = [], []
    for c, (h, s, v) in BASE.items():
        sats = np.linspace(0.37, 0.50, 25) if c == "pink" else s * rng.uniform(0.92, 1.08, 25)
        for sat in sats:
            hists.append(color_histogram(pixels(rng, (h + rng.uniform(-4, 4), min(sat, 1.0), v))))
            truth.append(c)
    return np.array(hists), np.array(truth)


def test_the_grid_is_perceptions_layout():
    assert COLOR_GRID == (N_HUE, N_SAT, N_GREY) and N_HUE * N_SAT + N_GREY == N_BINS


def test_sharing_keeps_the_mass_and_moves_an_eighth_to_each_saturation_neighbour():
    x = np.zeros((2, N_BINS))
    x[0, 11 * 3 + 1] = 1.0  # rose, middle saturation
    x[1, 11 * 3 + 0], x[1, 38] = 0.5, 0.5  # rose, lowest saturation, and a grey bin
    y = share_saturation(x, COLOR_GRID)
    assert np.allclose(y.sum(axis=1), 1.0)
    assert np.allclose(y[0, 33:36], [0.125, 0.75, 0.125])
    assert np.allclose(y[1, 33:36], [0.4375, 0.0625, 0.0]) and y[1, 38] == 0.5


def test_a_colour_across_a_saturation_edge_is_one_percept():
    # Without the sharing the pinks above the edge (most pixels in the middle saturation bin) are
    # a cluster of their own, bin for bin as far from the other pinks as red is from brown.
    rng = np.random.default_rng(0)
    x, truth = objects(rng)
    above = np.array([h[33:36].argmax() == 1 for h in x]) & (truth == "pink")
    assert 3 <= above.sum() <= 10  # the edge does cut the pinks
    order = rng.permutation(len(x))
    clusterer = ModalityClusterer(default_configs()[COLOR])
    clusterer.add(x[order])
    clusterer.update()
    labels = clusterer.ids
    assert len(set(labels) - {-1}) == 5
    assert adjusted_rand_score(truth[order], labels) > 0.95
