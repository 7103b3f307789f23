"""Exact, faster replacements for the two slow loops of LeRobot's `RunningQuantileStats`.

LeRobot computes per-episode statistics with a 5000-bin histogram per feature dimension and
reads five quantiles off it. Its loops cost about 0.16 s per 65-frame episode here (the
200-dimensional global path and the 84 x 84 x 3 costmap dominate), a quarter of the CPU
time of generating an episode. These versions give bit-identical histograms and quantiles
(`tests/test_generate.py` compares them with LeRobot's on real episodes):
- histograms: `np.histogram` with explicit edges sorts the column; here each value's bin is
  found with one `searchsorted` and counted with `bincount`, with the same half-open bins,
  closed last bin and out-of-range values dropped. Integer-valued columns (image pixels) are
  first reduced to (value, count) pairs, so a 460k-pixel channel costs one `bincount`;
- quantiles: one cumulative sum per dimension instead of one per (quantile, dimension); the
  first index where it reaches the target is the count of entries below it, as
  `searchsorted(side="left")` finds it, and the interpolation is the same float64 arithmetic;
- uint8 images: per-channel pixel counts give min, max, the histogram and the quantiles
  bit-identical, and the mean and the mean of squares exactly (float64, then cast to
  float32). Here an image's mean and std differ from LeRobot's: its float32 sums over
  ~460k pixels drift (mean by 0.1%, std by up to 8% on a costmap episode), ours are the
  exact values to float32 rounding. Everything else is bit-identical.
"""

from __future__ import annotations

import contextlib

import numpy as np

_INTEGER_FAST_PATH_MIN = 4096  # below this many values the plain path is cheaper
_INTEGER_FAST_PATH_MAX = 1 << 16


def histogram_counts(values: np.ndarray, edges: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Counts of `values` in the bins of `edges`, as `np.histogram(values, bins=edges)`."""
    n_bins = len(edges) - 1
    idx = np.searchsorted(edges, values, side="right") - 1
    idx[(idx == n_bins) & (values == edges[-1])] = n_bins - 1  # the last bin is closed
    keep = (idx >= 0) & (idx < n_bins)
    w = None if weights is None else weights[keep]
    return np.bincount(idx[keep], weights=w, minlength=n_bins)[:n_bins]


def _column_histogram(column: np.ndarray, edges: np.ndarray) -> np.ndarray:
    if len(column) >= _INTEGER_FAST_PATH_MIN:
        as_int = column.astype(np.int64)
        lo, hi = int(as_int.min()), int(as_int.max())
        if 0 <= lo and hi < _INTEGER_FAST_PATH_MAX and np.array_equal(as_int, column):
            counts = np.bincount(as_int)
            present = np.flatnonzero(counts)
            return histogram_counts(present.astype(column.dtype), edges, counts[present].astype(np.float64))
    return histogram_counts(column, edges)


def image_feature_stats(images: np.ndarray, quantile_list: list[float] | None = None) -> dict:
    """`get_feature_stats(images, axis=(0, 2, 3), keepdims=True)` for (N, C, H, W) uint8."""
    from lerobot.datasets.compute_stats import RunningQuantileStats, _reshape_stats_by_axis

    n, c, h, w = images.shape
    counts = np.stack([np.bincount(images[:, i].ravel(), minlength=256) for i in range(c)])
    levels = np.arange(256, dtype=np.float64)
    rs = RunningQuantileStats(quantile_list)
    present = counts > 0
    rs._count = n * h * w
    rs._min = np.array([np.flatnonzero(p)[0] for p in present], dtype=np.float32)
    rs._max = np.array([np.flatnonzero(p)[-1] for p in present], dtype=np.float32)
    rs._mean = ((counts * levels).sum(axis=1) / rs._count).astype(np.float32)
    rs._mean_of_squares = ((counts * levels**2).sum(axis=1) / rs._count).astype(np.float32)
    rs._bin_edges = [np.linspace(rs._min[i] - 1e-10, rs._max[i] + 1e-10, rs._num_quantile_bins + 1) for i in range(c)]
    rs._histograms = []
    for i in range(c):
        values = np.flatnonzero(present[i])
        rs._histograms.append(histogram_counts(values.astype(np.float32), rs._bin_edges[i], counts[i, values].astype(np.float64)))
    stats = rs.get_statistics()
    stats["count"] = np.array([n])
    return _reshape_stats_by_axis(stats, (0, 2, 3), True, images.shape)


def update_histograms(self, batch: np.ndarray) -> None:
    for i in range(batch.shape[1]):
        self._histograms[i] += _column_histogram(batch[:, i], self._bin_edges[i])


def compute_quantiles(self) -> list[np.ndarray]:
    cumsum = np.cumsum(np.stack(self._histograms), axis=1)  # (dims, bins)
    edges = np.stack(self._bin_edges)  # (dims, bins + 1)
    n_bins = cumsum.shape[1]
    rows = np.arange(len(cumsum))
    results = []
    for q in self._quantile_list:
        target = q * self._count
        idx = (cumsum < target).sum(axis=1)
        inner = np.clip(idx, 1, n_bins - 1)
        before = cumsum[rows, inner - 1]
        in_bin = cumsum[rows, inner] - before
        with np.errstate(divide="ignore", invalid="ignore"):
            fraction = (target - before) / in_bin
        interpolated = edges[rows, inner] + fraction * (edges[rows, inner + 1] - edges[rows, inner])
        value = np.where(in_bin == 0, edges[rows, inner], interpolated)
        value = np.where(idx == 0, edges[:, 0], value)
        value = np.where(idx >= n_bins, edges[:, -1], value)
        # LeRobot builds np.array() from scalars: edge values keep the edges' dtype, and
        # the array is float64 as soon as one value is interpolated.
        interpolated_any = ((idx > 0) & (idx < n_bins) & (in_bin != 0)).any()
        results.append(value if interpolated_any else value.astype(edges.dtype))
    return results


@contextlib.contextmanager
def exact_fast_stats():
    """Use the faster loops in LeRobot's statistics while the context is open."""
    from lerobot.datasets import compute_stats
    from lerobot.datasets.compute_stats import RunningQuantileStats

    original_feature_stats = compute_stats.get_feature_stats

    def get_feature_stats(array, axis, keepdims, quantile_list=None):
        if axis == (0, 2, 3) and keepdims and array.dtype == np.uint8 and array.shape[0] >= 1:
            return image_feature_stats(array, quantile_list)
        return original_feature_stats(array, axis, keepdims, quantile_list)

    originals = RunningQuantileStats._update_histograms, RunningQuantileStats._compute_quantiles
    RunningQuantileStats._update_histograms = update_histograms
    RunningQuantileStats._compute_quantiles = compute_quantiles
    compute_stats.get_feature_stats = get_feature_stats
    try:
        yield
    finally:
        RunningQuantileStats._update_histograms, RunningQuantileStats._compute_quantiles = originals
        compute_stats.get_feature_stats = original_feature_stats
