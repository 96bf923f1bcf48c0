"""Real device drivers: sans-I/O wire codecs plus thin I/O layers (imported as tpc_hw.drivers)."""
