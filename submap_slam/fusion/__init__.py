"""Global fusion with GTSAM — the only package that imports gtsam.

- :mod:`.conversions`: numpy ↔ gtsam poses, points, noise models, keys;
- :mod:`.batch`: the reference solver, Levenberg–Marquardt on the whole landmark SLAM problem;
- :mod:`.pose_graph` and :mod:`.joint`: fusion of closed submaps.
"""
