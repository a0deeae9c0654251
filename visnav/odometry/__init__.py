"""Visual odometry: stereo (6-DoF) and planar (downward camera + altitude) ego-motion by SVD, with
velocities and covariances for INS aiding. See docs/odometry.md."""
