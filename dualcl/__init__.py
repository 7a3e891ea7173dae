"""dualcl: dual curriculum learning for multi-UAV pursuit-evasion, on CPU or GPU."""
__version__ = "0.1.0"
