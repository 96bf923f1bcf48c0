"""tpc-hw: hardware abstraction and device drivers for Tactile Policy Correction on the iCub."""

__version__ = "0.1.0"
