"""The simulated lab: objects and their grasp regions, a simulated teacher, the papers' experiments.

Used by ``tpc-hw demo`` (``./run demo``) to reproduce the experiments of seed 002, Ch. 3 on the
embedded all-simulated rig.
"""
