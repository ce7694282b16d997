"""HAL selection shared by the verbs that drive a robot (``stand``, ``run``).

``--hal can`` on the ``virtual`` interface runs the emulated motor bank (MuJoCo physics behind
real MIT frames on a python-can virtual bus); on ``socketcan`` it talks to real motors.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from rbfm_sdk.errors import ConfigError


def add_hal_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hal", default="mujoco", metavar="BACKEND",
                        help="HAL backend: mujoco (the emulator, default), mock, can, unitree")
    parser.add_argument("--emulator", choices=("process", "thread"), default="process",
                        help="--hal mujoco in real time: physics in its own process (default; "
                             "as a real robot, outside the loop's process) or on a thread of "
                             "the loop's process (the old path, sharing its GIL)")
    parser.add_argument("--can-interface", choices=("virtual", "socketcan"), default="virtual",
                        help="--hal can: python-can interface (virtual: emulated motors)")
    parser.add_argument("--channel", action="append", default=None, metavar="NAME",
                        help="--hal can: bus channel(s) in the motor map's bus order")
    parser.add_argument("--dds-interface", default="", metavar="NIC",
                        help="--hal unitree: the network interface on the robot's "
                             "192.168.123.x network, e.g. enp3s0 (default: CycloneDDS's choice)")
    parser.add_argument("--dds-domain", type=int, default=0, metavar="N",
                        help="--hal unitree: DDS domain id (0 on the robot; Unitree's MuJoCo "
                             "simulator uses 1 on lo)")


def backend_options(args: argparse.Namespace, wanted: dict[str, Any]) -> dict[str, Any]:
    """Options for ``create_backend(args.hal, ...)``: the emulator options in ``wanted`` go to
    the backend itself or, for CAN on ``virtual``, to the MuJoCo emulator behind the bus.
    Options the backend does not have are dropped; an explicit request for one (``lockstep``
    on a real bus) is an error."""
    from rbfm_sdk.hal import backend_class

    if getattr(args, "emulator", "process") == "thread":
        wanted = {**wanted, "process": False}
    if args.hal == "unitree":
        wanted = {**wanted, "network_interface": getattr(args, "dds_interface", ""),
                  "domain_id": getattr(args, "dds_domain", 0)}
    if args.hal != "can":
        return _known(args.hal, wanted)
    options: dict[str, Any] = {"interface": args.can_interface}
    if args.channel:
        options["channels"] = tuple(args.channel)
    if args.can_interface == "virtual":
        emulator = dict(wanted)
        if emulator.pop("lockstep", True) is False:
            raise ConfigError("--hal can on the virtual bus runs the emulated motor bank in "
                              "lockstep; --realtime needs real motors (--can-interface socketcan)")
        options.update(lockstep=True, emulator="mujoco",
                       emulator_options=_known("mujoco", emulator))
    valid = {f.name for f in dataclasses.fields(backend_class("can").Options)}
    return {k: v for k, v in options.items() if k in valid}


def _known(name: str, wanted: dict[str, Any]) -> dict[str, Any]:
    from rbfm_sdk.hal import backend_class

    valid = {f.name for f in dataclasses.fields(backend_class(name).Options)}
    return {k: v for k, v in wanted.items() if k in valid}
