"""submap_slam: large-scale 2D landmark SLAM with local EKF submaps and GTSAM fusion."""

__version__ = "0.1.0"
