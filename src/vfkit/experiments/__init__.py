"""Experiments beside the seed's study: the station, an operator model and metrics wired
together on other tissue.

- :mod:`vfkit.experiments.dome` -- the seed's three tasks on a dome phantom, with the
  surface laws (``vfkit dome``);
- :mod:`vfkit.experiments.camera` -- the simulated camera's run: calibrate, register the
  tissue, trace the laser pointer into a contour (``vfkit vision``);
- :mod:`vfkit.experiments.breathing` -- the same on breathing tissue, re-registered at the
  camera's rate while the operator follows the contour (``vfkit vision``, not ``--still``).

They sit above :mod:`vfkit.station` and beside :mod:`vfkit.study` (whose operator models and
calibration they use); the libraries they exercise (:mod:`vfkit.specify`,
:mod:`vfkit.vision`, :mod:`vfkit.fixtures`) never import them (docs/architecture.md).
"""
