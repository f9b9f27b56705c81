"""Simulated plant (MuJoCo): the PUMA 560 with sensors, tool and phantom surfaces."""

from vfkit.sim.plant import BoxPhantom, MeshPhantom, PlanePhantom, PlantConfig, PumaPlant, Sensors

__all__ = ["BoxPhantom", "MeshPhantom", "PlanePhantom", "PlantConfig", "PumaPlant", "Sensors"]
