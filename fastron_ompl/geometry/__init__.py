"""Geometry: the robot (batched FK, Jacobians), its ball covers, and the exact collision checks
(coal/fcl ground truth, the exact ball checker). Imports nothing above it."""
