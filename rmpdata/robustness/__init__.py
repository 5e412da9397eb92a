"""Robustness curves: how forecasts degrade as observations are lost (``rmpdata robustness``).

For every level of one or more benchmark suites (``rmpdata splits make``) every model predicts from the
level's observed history and is scored with the source's official metrics; the result is a tidy table
with each model's relative degradation and first-10%-loss level, ``curves.png`` per family and a report.

Entry points: :func:`run_robustness`, :func:`make_predictors` (models from command-line specs), the
predictor kinds in :mod:`rmpdata.robustness.predictors`. No torch here: a trained run is predicted by
``rmpdata.train.predict``, imported only when one is scored.
"""

from rmpdata.robustness.predictors import ConstantTurnRate, ExternalPredictions, TrainedRun, make_predictors
from rmpdata.robustness.report import RobustnessSummary, run_robustness

__all__ = [
    "ConstantTurnRate",
    "ExternalPredictions",
    "RobustnessSummary",
    "TrainedRun",
    "make_predictors",
    "run_robustness",
]
