"""Colour descriptor of an object: a normalized hue-saturation histogram with achromatic bins.

Hue and saturation do not change when the light gets brighter or dimmer (they are ratios of the RGB
channels), so they describe the surface rather than the lighting. Hue is meaningless for grey,
white and black pixels, which are common on household objects; those pixels go to a few brightness
bins instead, so that "white", "grey" and "black" stay distinguishable (these bins are the only part
that depends on the lighting level).

Bins of the descriptor (``N_BINS`` = 40), in this order:

* 0-35: chromatic pixels (saturation >= ``MIN_SATURATION`` and chroma, value x saturation, >=
  ``MIN_CHROMA``), 12 hue bins of 30 degrees, the sectors of the 12-part colour wheel (bin 0
  centred on red, 0 degrees; then orange 30, yellow 60, chartreuse 90, green 120, spring green 150,
  cyan 180, azure 210, blue 240, violet 270, magenta 300, rose 330) times 3 saturation bins
  (``MIN_SATURATION``-0.47, 0.47-0.73, 0.73-1), index ``hue_bin * 3 + saturation_bin``;
* 36-39: achromatic pixels (the others), 4 value (brightness) bins centred on 0.125 (black), 0.375
  (dark grey), 0.625 (light grey) and 0.875 (white).

A pixel is **shared between the two hue bins** whose centres enclose its hue, and an achromatic
pixel **between the two brightness bins** around its value, in proportion to its nearness (linear
interpolation; below 0.125 all black, above 0.875 all white), so that a small change of a pixel's
colour is a small change of the histogram wherever the bin edges lie. Saturation bins stay hard.

Why: measured on the simulated scenario (clustering core, defaults, online in scenario order,
colour ARI of seeds 0 / 1 / 2 / 3 / 4 / 7 / 11): hard bins with a value floor (``MIN_VALUE`` =
0.15) 1.0 / 1.0 / 1.0 / 0.929 / 0.777 / 0.855 / 0.777; these shared bins with the chroma floor
1.0 on all seven. The light, not the surface, sets a grey object's brightness (gain, shading): one
white object's pixels spread over values 0.3-1, and a hard edge at 0.75 cut that spread where the
light put it (seed 3: white in two clusters, 11 + 13). Brown is a dark orange: in shade its pixels
fall below a value of 0.15 while keeping their hue (saturation 0.7), and with the value floor they
went to the black bin, up to 94 % of an object's pixels (seed 7: brown in three clusters).
The chroma floor keeps them chromatic and still sends near-black pixels, whose hue is the sensor
noise's (2.5 levels of 255 in the simulator: chroma under 0.04), to the grey bins. Each change
alone does not hold: shared brightness bins alone 0.898 on seed 7; shared hues on the value
floor split brown on seed 0 (0.951, its hue varies between objects about the red/orange edge);
the chroma floor on hard hues merges pink and white on seeds 0-4 (0.777); shared saturation bins
cost seed 2 (0.777); a soft chromatic/achromatic transition bridges brown and white (seed 3: 0.777).

Why 30-degree hues: brown is a dark orange (hue 20-35 degrees) and yellow sits at 45-65; with
45-degree bins (bin 1 spanning 22.5-67.5) both fall in one bin and differ only in brightness, which
the chromatic bins ignore on purpose. Measured on the simulated scenario's 125 objects, the colour
clusters' adjusted Rand index went from 0.475 (8 hues) to 1.0 (12 hues), with no brightness split
(so the histogram stays as lighting-tolerant as before).

The segmentation's colour merge (:mod:`services.perception.segmentation`) compares pieces of one
object under different shading and keeps hard bins (:func:`color_bins`, the value floor
``MIN_VALUE``) with the wider 45-degree hues (``MERGE_HUES`` = 8, ``MERGE_BINS`` = 28 bins, same
layout): its thresholds were tuned on mOSD with them.

The histogram sums to 1 (all zeros for an object without colour).
"""

from __future__ import annotations

import numpy as np

from services.perception.compiled import kernel

N_HUE = 12
N_SAT = 3
N_GREY = 4
N_BINS = N_HUE * N_SAT + N_GREY
MERGE_HUES = 8
MERGE_BINS = MERGE_HUES * N_SAT + N_GREY
MIN_SATURATION = 0.2
MIN_VALUE = 0.15
# Value x saturation: above the sensor's colour noise on near-black pixels (see the module docstring).
MIN_CHROMA = 0.05


def rgb_to_hsv(rgb: np.ndarray):
    """Hue (degrees, 0-360), saturation and value (0-1) of uint8 RGB colours of shape (N, 3),
    each float32 (N,): :func:`_hsv` per colour."""
    return _hsv_arrays(np.ascontiguousarray(rgb, dtype=np.uint8).reshape(-1, 3))


def color_bins(rgb: np.ndarray, n_hue: int = N_HUE) -> np.ndarray:
    """Bin of each uint8 RGB colour of shape (N, 3), see the module docstring.

    ``n_hue`` hue sectors (bin 0 centred on red): bins 0 to ``n_hue * N_SAT + N_GREY - 1``.
    """
    h, s, v = rgb_to_hsv(rgb)
    chromatic = (s >= MIN_SATURATION) & (v >= MIN_VALUE)
    # Shift by half a bin so that bin 0 is centred on pure red (hue 0 = 360).
    hue_bin = (((h + 180.0 / n_hue) % 360.0) // (360.0 / n_hue)).astype(np.int64) % n_hue
    sat_bin = np.clip(((s - MIN_SATURATION) / (1.0 - MIN_SATURATION) * N_SAT).astype(np.int64),
                      0, N_SAT - 1)
    grey_bin = np.clip((v * N_GREY).astype(np.int64), 0, N_GREY - 1)
    return np.where(chromatic, hue_bin * N_SAT + sat_bin, n_hue * N_SAT + grey_bin)


def color_histogram(rgb: np.ndarray) -> np.ndarray:
    """Normalized colour histogram of an object's pixels (achromatic pixels shared between two
    brightness bins, see the module docstring).

    Parameters
    ----------
    rgb : ndarray of uint8, shape (N, 3)
        RGB colour of each point.

    Returns
    -------
    hist : ndarray of float32, shape (N_BINS,)
        Fractions of the points per bin (see the module docstring), summing to 1, or zeros when
        N == 0.
    """
    if len(rgb) == 0:
        return np.zeros(N_BINS, dtype=np.float32)
    hist = _histogram_weights(np.ascontiguousarray(rgb, dtype=np.uint8)).astype(np.float32)
    return hist / hist.sum()


_F = np.float32


@kernel
def _hsv(red, green, blue):
    """Hue (degrees), saturation and value of one uint8 colour, float32: value the largest channel,
    saturation its spread over it, hue from which channel is largest, in float32 with numpy's
    remainder (``fmod``, then the divisor added to a negative result)."""
    r, g, b = _F(red) / _F(255.0), _F(green) / _F(255.0), _F(blue) / _F(255.0)
    v = max(max(r, g), b)
    spread = v - min(min(r, g), b)
    s = spread / max(v, _F(1e-12)) if v > 0 else _F(0.0)
    safe = max(spread, _F(1e-12))
    if v == r:
        h = np.fmod((g - b) / safe, _F(6.0))
        if h < 0:
            h += _F(6.0)
        elif h == 0:
            h = _F(0.0)
    elif v == g:
        h = (b - r) / safe + _F(2.0)
    else:
        h = (r - g) / safe + _F(4.0)
    h = h * _F(60.0)
    if not spread > 0:
        h = _F(0.0)
    return h, s, v


@kernel
def _hsv_arrays(rgb):
    """:func:`_hsv` of each colour of ``rgb`` (N, 3) uint8: hue, saturation, value, float32 (N,)."""
    n = rgb.shape[0]
    hue, sat, val = np.empty(n, dtype=np.float32), np.empty(n, dtype=np.float32), np.empty(n, dtype=np.float32)
    for i in range(n):
        hue[i], sat[i], val[i] = _hsv(rgb[i, 0], rgb[i, 1], rgb[i, 2])
    return hue, sat, val


@kernel
def _histogram_weights(rgb):
    """The histogram's weights per bin (N_BINS,) float64 before normalization, summed in the
    order ``np.bincount`` summed the four weight arrays it replaced: every chromatic pixel's lower
    hue share, their upper shares, every grey pixel's lower brightness share, their upper ones."""
    n = rgb.shape[0]
    hist = np.zeros(N_BINS)
    h_low = np.empty(n, dtype=np.int64)
    sat = np.empty(n, dtype=np.int64)
    h_up = np.empty(n, dtype=np.float32)
    g_low = np.empty(n, dtype=np.int64)
    g_up = np.empty(n)
    chromatic = np.empty(n, dtype=np.bool_)
    for i in range(n):
        h, s, v = _hsv(rgb[i, 0], rgb[i, 1], rgb[i, 2])
        chromatic[i] = s >= _F(MIN_SATURATION) and v * s >= _F(MIN_CHROMA)
        if chromatic[i]:
            # Hue position between the sector centres (sector k centred on k * 30 degrees).
            t = h / _F(360.0 / N_HUE)
            low = np.floor(t)
            h_up[i] = t - low
            h_low[i] = int(low) % N_HUE
            k = int((s - _F(MIN_SATURATION)) / _F(1.0 - MIN_SATURATION) * _F(N_SAT))
            sat[i] = min(max(k, 0), N_SAT - 1)
        else:
            # Brightness position between the grey bin centres: 0 at black's, N_GREY - 1 at white's.
            g = min(max(v * _F(N_GREY) - _F(0.5), _F(0.0)), _F(N_GREY - 1))
            g_low[i] = min(int(g), N_GREY - 2)
            g_up[i] = np.float64(g) - np.float64(g_low[i])
    for i in range(n):
        if chromatic[i]:
            hist[h_low[i] * N_SAT + sat[i]] += np.float64(_F(1.0) - h_up[i])
    for i in range(n):
        if chromatic[i]:
            hist[((h_low[i] + 1) % N_HUE) * N_SAT + sat[i]] += np.float64(h_up[i])
    grey0 = N_HUE * N_SAT
    for i in range(n):
        if not chromatic[i]:
            hist[grey0 + g_low[i]] += 1.0 - g_up[i]
    for i in range(n):
        if not chromatic[i]:
            hist[grey0 + g_low[i] + 1] += g_up[i]
    return hist


def label_histograms(bins: np.ndarray, labels: np.ndarray, n_labels: int, n_bins: int = N_BINS) -> np.ndarray:
    """Normalized colour histograms of several pixel sets at once.

    Parameters
    ----------
    bins : ndarray of int, shape (N,)
        :func:`color_bins` of each pixel.
    labels : ndarray of int, shape (N,)
        Set of each pixel (0 to ``n_labels - 1``; negative: none).
    n_labels : int
    n_bins : int
        Number of bins of ``bins`` (``MERGE_BINS`` for :func:`color_bins` with ``MERGE_HUES``).

    Returns
    -------
    hists : ndarray of float32, shape (n_labels, n_bins)
        Each row sums to 1 (zeros for an empty set).
    """
    keep = labels >= 0
    counts = np.bincount(labels[keep] * n_bins + bins[keep], minlength=n_labels * n_bins)
    hists = counts.reshape(n_labels, n_bins).astype(np.float32)
    totals = hists.sum(axis=1, keepdims=True)
    return np.divide(hists, totals, out=np.zeros_like(hists), where=totals > 0)


def histogram_intersection(a: np.ndarray, b: np.ndarray) -> float:
    """Similarity of two normalized histograms, 0 (disjoint) to 1 (identical)."""
    return float(np.minimum(a, b).sum())
