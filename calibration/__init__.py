"""Skin calibration: module positions, optoelectronic-to-force models, tare; stored as versioned data."""
