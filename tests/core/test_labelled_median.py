"""``labelled_median`` is ``scipy.ndimage.median`` over the labelled cells only: the same medians."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from dynmap_cli.core.grid import labelled_median


def test_the_same_medians_as_ndimage() -> None:
    rng = np.random.default_rng(3)
    values = rng.random((60, 80)) * 100
    labels = np.zeros((60, 80), np.int32)
    labels[5:15, 5:20] = 1
    labels[30:33, 40:70] = 2
    labels[50, 10] = 3
    labels[20:25, 60:65] = 4  # a label that is not asked for
    for idx in (np.arange(1, 4), np.array([2]), np.array([3, 1])):
        np.testing.assert_array_equal(labelled_median(values, labels, idx), ndimage.median(values, labels, idx))
    ints = rng.integers(0, 9, (60, 80)).astype(np.uint32)  # even counts of cells: the mean of the middle two
    np.testing.assert_array_equal(
        labelled_median(ints, labels, np.arange(1, 5)), ndimage.median(ints, labels, np.arange(1, 5))
    )
    # label 0 asked for, or boolean labels: ndimage itself
    with_zero = np.arange(0, 3)
    np.testing.assert_array_equal(labelled_median(values, labels, with_zero), ndimage.median(values, labels, with_zero))
    mask = labels > 0
    assert labelled_median(values, mask, 1) == ndimage.median(values, mask, 1)


def test_few_cells_with_large_labels_and_labels_without_cells() -> None:
    values = np.arange(100, dtype=np.float64).reshape(10, 10)
    labels = np.zeros((10, 10), np.int32)
    labels[2, 3] = 900  # more than the cells kept: ndimage takes its other path
    labels[7, 1:4] = 77
    np.testing.assert_array_equal(labelled_median(values, labels, [77, 900]), ndimage.median(values, labels, [77, 900]))
    # a label without a cell has no median (ndimage gives some cell's value there)
    np.testing.assert_array_equal(labelled_median(values, labels, np.array([77, 5])), [72.0, np.nan])
    assert np.isnan(labelled_median(values, labels, 5))
    np.testing.assert_array_equal(labelled_median(values, np.zeros((10, 10), np.int32), [1, 2]), [np.nan, np.nan])
