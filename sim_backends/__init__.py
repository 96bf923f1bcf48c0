"""Simulated devices, world, teacher and wire-level device emulators (tpc_hw.sim_backends)."""
