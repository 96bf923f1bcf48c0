"""Recordings of tpc-hw streams (MCAP files) and their replay through the device interfaces."""
