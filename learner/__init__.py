"""Learning: lifted models, iteration-domain Kalman filter, QP input update, ILC algorithms.

Signals are time-major numpy arrays ``(N, n_axes)``; lifted vectors are their row-major
flattening. Inputs ``u(0..N-1)`` map to outputs ``y(1..N)`` (one-step shift).
"""

from learner.algorithms import KalmanILC, PTypeILC, QuadraticILC
from learner.errors import LearnerError
from learner.kalman import IterationKalman, KalmanParams
from learner.lifted import LiftedModel
from learner.qp import (
    InputConstraints,
    InputQP,
    Weights,
    constraint_violation,
    project_onto_constraints,
)

__all__ = [
    "InputConstraints",
    "InputQP",
    "IterationKalman",
    "KalmanILC",
    "KalmanParams",
    "LearnerError",
    "LiftedModel",
    "PTypeILC",
    "QuadraticILC",
    "Weights",
    "constraint_violation",
    "project_onto_constraints",
]
