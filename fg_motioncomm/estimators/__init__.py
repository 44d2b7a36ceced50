"""Estimators: batched multi-hypothesis EKF (Algorithm 1), iSAM2 per hypothesis, initialisation."""
