"""The control law and what feeds it: APC (the paper's eqs.), perception, the guard, the leader's
planner. Pure functions and small state; no I/O.
"""
