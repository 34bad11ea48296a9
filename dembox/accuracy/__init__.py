"""Accuracy against cost: what a run's answer is worth and what it costs (docs/accuracy.md).

`dembox study dt` / `dembox study kn` run one scenario at several time steps or
stiffnesses (``dembox.accuracy.study``), measure each run's answer
(``dembox.accuracy.measures``: an impact's energy restitution, a brick's corner
trajectory, a deposit's metrics) and its wall time, and write the errors against a
reference to NetCDF with a log-log figure (``dembox.accuracy.figures``).
"""
