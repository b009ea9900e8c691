"""Feed an estimator one step at a time, as a robot would, and watch its pose uncertainty.

Only odometry and detections go in; the truth is used afterwards, to score the final pose.
"""

import numpy as np

from submap_slam import EstimatorSetup, make_estimator
from submap_slam.datasets import SensorConfig, ToolboxWorldConfig, simulate

dataset = simulate(ToolboxWorldConfig(sensor=SensorConfig(clutter_rate=0.5)), seed=7)
estimator = make_estimator("ekf", EstimatorSetup.from_dataset(dataset), {"association": {"mode": "nn"}})

for k, step in enumerate(dataset.steps, start=1):
    estimator.process(step.without_ids())  # unknown association: hide the ids
    if k % 1000 == 0:
        pose, cov = estimator.current_pose()
        print(f"step {k:5d}: pose {np.round(pose, 2)}  position σ {np.sqrt(cov[0, 0] + cov[1, 1]):.3f} m")

estimator.finalize()
pose, _ = estimator.current_pose()
error = np.hypot(*(pose[:2] - dataset.truth.poses[-1, :2]))
print(f"final position error {error:.3f} m, {len(estimator.landmark_map())} landmarks mapped, "
      f"{estimator.diagnostics()['pruned']} provisional landmarks pruned")
