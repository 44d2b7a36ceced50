"""Estimators: batched multi-hypothesis EKF (Algorithm 1), iSAM2 per hypothesis, initialisation."""

#: Estimator names, in the order the commands list them.
ESTIMATORS = ("ekf", "isam2")
#: The estimator every command and the Python API use unless told otherwise (``ISAM2Settings()``
#: for ``isam2``); ``fgmc demo``, ``run``, ``replay``, ``render`` and ``experiment`` all read it.
DEFAULT_ESTIMATOR = "isam2"
