"""Worlds other than quadjax's own plant: physics engines the controller flies in unchanged.

* :mod:`quadjax.worlds.mujoco`: MuJoCo (the optional extra ``[mujoco]``), its model generated
  from the scenario's own numbers.
"""

__all__ = ["mujoco"]
