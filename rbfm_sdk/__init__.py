"""rbfm-sdk: run the ReactiveBFM closed-loop planner + tracker on a Unitree G1.

Importing this package imports neither torch, mujoco nor python-can; those load when a
backend, a model or an exporter is first used.
"""

__version__ = "0.1.0"
