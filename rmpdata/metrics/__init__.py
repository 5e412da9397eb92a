"""Official motion-forecasting metrics, vectorised, without TensorFlow.

Waymo (minADE, minFDE, miss rate, overlap rate, mAP, Soft mAP) and Argoverse 1/2 (minADE, minFDE, MR,
brier-minFDE, ...).

Entry points: :func:`rmpdata.metrics.evaluate.evaluate` (predictions table x dataset -> scores),
:mod:`rmpdata.metrics.waymo` and :mod:`rmpdata.metrics.argoverse` (array-level metrics),
:mod:`rmpdata.metrics.submission` (official submission files).
"""

from rmpdata.metrics.evaluate import METRICS, EvaluationOptions, evaluate

__all__ = ["METRICS", "EvaluationOptions", "evaluate"]
