"""Simulated plant (MuJoCo): the PUMA 560 with sensors, tool and phantom surfaces."""

from vfkit.sim.plant import (
    BoxPhantom,
    DomePhantom,
    MeshPhantom,
    PlanePhantom,
    PlantConfig,
    PumaPlant,
    Sensors,
)

__all__ = [
    "BoxPhantom",
    "DomePhantom",
    "MeshPhantom",
    "PlanePhantom",
    "PlantConfig",
    "PumaPlant",
    "Sensors",
]
