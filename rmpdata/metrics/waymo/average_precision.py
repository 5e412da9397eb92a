"""Average precision of the Waymo metrics: mAP and Soft mAP from sorted (confidence, true positive) records, as the official op computes them."""

from __future__ import annotations

import numpy as np

from rmpdata.arrays import BoolArray, FloatArray

# --- AP ----------------------------------------------------------------------------------------------


def average_precision(
    confidence: FloatArray,
    true_positive: BoolArray,
    num_ground_truth: int,
    *,
    float32_like_official: bool = True,
) -> float:
    """Interpolated average precision of pooled PR samples (``ComputeMeanAveragePrecision``).

    Samples are sorted by confidence (descending; false positives first among equal confidences); the
    area is that under the monotone precision envelope up to the largest recall reached, summed the
    op's way: walking back from the last point, each point whose precision is strictly higher than
    every later one closes a rectangle.

    Args:
        confidence: (S,) sample confidences.
        true_positive: (S,) bool, whether each sample matched.
        num_ground_truth: the bucket's count of ground-truth objects.
        float32_like_official: precision and recall are ``float`` in the op's ``PrSample`` and each
            rectangle is a float product (added to a double total); ``False`` computes in float64.

    Returns:
        AP in [0, 1]; 0 for no samples.
    """
    confidence = np.asarray(confidence, dtype=np.float64)
    tp = np.asarray(true_positive, dtype=bool)
    if confidence.size == 0:
        return 0.0
    dtype = np.float32 if float32_like_official else np.float64
    order = np.lexsort((tp, -confidence))
    positives = np.cumsum(tp[order]).astype(dtype)
    precision = positives / np.arange(1, positives.size + 1).astype(dtype)
    recall = positives / dtype(num_ground_truth) if num_ground_truth else np.zeros_like(positives)
    # Records: points whose precision beats every later point's (the last point starts the walk).
    later_best = np.concatenate((np.maximum.accumulate(precision[::-1])[::-1][1:], [-np.inf]))
    record = np.flatnonzero(precision > later_best)  # ascending; always ends with the last point
    p_rec, r_rec = precision[record], recall[record]
    # Walking back: each record closes best.precision * (best.recall - record.recall), then the
    # leftmost record adds its whole recall; the double total adds the terms in that order.
    widths = (r_rec[1:] - r_rec[:-1]).astype(dtype)
    terms = np.concatenate(((p_rec[1:] * widths)[::-1], [r_rec[0] * p_rec[0]])).astype(np.float64)
    return float(np.cumsum(terms)[-1])
