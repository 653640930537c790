"""The shared physics: kinematics, rigid-body dynamics, the apparatus coupling, the drive.

One implementation each, used by the analysis, the simulations, the simulated
world and its compiled kernel (:mod:`hapticlab.model.kernel`). Imports only
NumPy, numba and :mod:`hapticlab.design`.
"""
