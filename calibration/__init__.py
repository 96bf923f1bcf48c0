"""Calibration procedures and the interactive touch-labelling tool (tpc_hw.calibration)."""
