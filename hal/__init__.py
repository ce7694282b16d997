"""The G1 hardware abstraction layer (installed as ``rbfm_sdk.hal``).

>>> from rbfm_sdk.config import load_robot_config
>>> from rbfm_sdk.hal import create_backend
>>> with create_backend("mock", load_robot_config()) as robot:
...     state = robot.read_state()

Backends: ``mock`` (scripted states, records commands, injects faults — for your tests),
``mujoco`` (the emulator, default), ``can`` (MIT-mode motors over python-can),
``unitree`` (DDS). None is imported until asked for.
"""

from rbfm_sdk.hal.base import BackendOptions, RobotBackend
from rbfm_sdk.hal.registry import (
    DEFAULT_BACKEND,
    available_backends,
    backend_class,
    create_backend,
    register_backend,
)
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState, RootPose

__all__ = [
    "DEFAULT_BACKEND",
    "BackendOptions",
    "Fault",
    "JointCommand",
    "RobotBackend",
    "RobotState",
    "RootPose",
    "available_backends",
    "backend_class",
    "create_backend",
    "register_backend",
]
