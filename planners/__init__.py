"""Planning with OMPL on a collision model: set-up, planning, verification and repair (``setup``), the
replanning loop among moving obstacles (``replanning``, ``spacetime``), episodes in simulated real
time (``execution``), sweeps over safety thresholds (``sweep``) and benchmarks (``benchmark``).
Installed as ``fastron_ompl.planners`` from the ``planners/`` folder."""
