"""Warp kernels of dexrep-warp, installed as ``dexrep_warp.kernels``."""
