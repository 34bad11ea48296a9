"""Calibration of the contact law from filmed impacts, and many-run studies on Dask.

Section 3 and Appendix B of Richefeu et al. (2012); docs/calibration.md.

* tracks.py: the tracks CSV (two orthogonal cameras) and its validation;
* block.py: the block's shape, frame, inertia, corners and tracked points;
* rigid.py: free flight (parabola, torque-free rotation);
* identify.py: synchronisation (Fig. 5) and E1 (Eq. 18) -> kinematics.py files;
* synth.py: synthetic films of simulated impacts;
* impact.py, objective.py: one impact simulated from its kinematics, E2 (Eq. 5);
* optimise.py, report.py, config.py: minimising E2G (Eq. 6), uncertainty, maps (Fig. 7);
* study.py: the Dask layer with its content-addressed cache; sweep.py: parameter grids
  and seed ensembles of a scenario.
"""
