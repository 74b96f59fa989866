"""Device drivers: tactile skin, robot arm, RGB-D camera, and their simulated twins.

Imports no other vtac package. Calibration reaches the drivers as plain data.
"""
