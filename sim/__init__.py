"""flock-sim: a MAVLink-speaking kinematic simulator of N vehicles in one process.

Entry points: ``flock-sim`` / ``python -m sim`` (:mod:`sim.cli`), ``flock-sim bench``
(:mod:`sim.bench`), and in process :class:`sim.simulator.Simulator`. See docs/sim.md.
"""
