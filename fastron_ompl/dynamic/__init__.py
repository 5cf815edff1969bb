"""Models among moving obstacles (report section 2): the IK shift of support points and the per-cycle
update."""
