"""Asset conversion (dexrep-usd): MJCF/URDF robots and meshes to Newton-ready USD, and the shipped assets_usd/."""
