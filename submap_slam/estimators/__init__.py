"""Estimators: the contract, the registry, and one module per method.

Importing this package registers every method in :data:`ESTIMATORS`: ``odometry``, ``ekf``,
``submap``, ``dc``, ``fastslam1``, ``fastslam2``, ``batch`` and ``isam2``. A new method subclasses :class:`Estimator`, decorates
itself with :func:`register` and is imported here (see ``docs/architecture.md``).
"""

from .base import Estimator, EstimatorSetup, LandmarkMap
from .registry import ESTIMATORS, estimator_class, make_estimator, register
from .ekf import EKFConfig, EKFSlamEstimator
from .odometry import OdometryConfig, OdometryEstimator
from .batch import BatchConfig, BatchEstimator
from .isam2 import ISAM2Config, ISAM2Estimator
from .submap import LoopClosureConfig, SubmapConfig, SubmapEstimator
from .dc import DCConfig, DCEstimator
from .fastslam import FastSLAM1Estimator, FastSLAM2Estimator, FastSLAMConfig

__all__ = [
    "Estimator",
    "EstimatorSetup",
    "LandmarkMap",
    "ESTIMATORS",
    "register",
    "estimator_class",
    "make_estimator",
    "EKFConfig",
    "EKFSlamEstimator",
    "OdometryConfig",
    "OdometryEstimator",
    "BatchConfig",
    "BatchEstimator",
    "ISAM2Config",
    "ISAM2Estimator",
    "LoopClosureConfig",
    "SubmapConfig",
    "SubmapEstimator",
    "FastSLAMConfig",
    "FastSLAM1Estimator",
    "FastSLAM2Estimator",
    "DCConfig",
    "DCEstimator",
]
