"""CAN tick cost: 29 MIT motors on python-can ``virtual`` buses, against bare python-can.

Measured in the same run (median and p90 over ``--ticks`` ticks, wall clock, µs):

* **baseline, 1 bus** — bare python-can: 29 frames sent, each echoed by a responder thread,
  29 received; no codec, no bookkeeping.
* **baseline, 4 buses** — the same split over the motor map's four buses (a responder each).
* **can: canned replies** — ``CanBackend.write_command`` against responders answering each id
  with a fixed valid reply: the host side of an exchange (what real motors would cost).
* **can: one exchange** — ``CanBackend.write_command``: validate, encode 29 MIT commands, send
  them bus by bus, gather and decode 29 replies from the emulated motor bank (mock physics).
* **can: real-time tick** — ``read_state`` (a poll exchange) + ``write_command``: what the
  50 Hz loop pays per tick on real motors (``lockstep=False``).
* **can: lockstep tick** — ``write_command`` + ``advance`` (a SYNC round) + ``read_state``.

The virtual bus has no wire time; the wire time the map implies on 1 Mbit/s buses is printed
beside it (busiest bus: motors × 2 frames × 130 bits per exchange). With ``--closed-loop-s``
it also runs the lockstep closed loop through MuJoCo over CAN against the direct emulator and
prints the state difference (also against the emulator driven with the command as the motors
decode it); with ``--faults`` it prints what each injected fault turns into.

    python benchmarks/bench_can.py
    python benchmarks/bench_can.py --ticks 2000 --closed-loop-s 5 --faults
"""

from __future__ import annotations

import argparse
import threading
import time
import uuid
from collections.abc import Callable

import can
import numpy as np

from rbfm_sdk.config import load_robot_config
from rbfm_sdk.hal import JointCommand, create_backend
from rbfm_sdk.hal import can_codec as codec
from rbfm_sdk.hal.can_bank import BankFault, MotorBank, decoded_by_motors
from rbfm_sdk.hal.can_config import BITS_PER_FRAME, load_can_map
from rbfm_sdk.hal.mock import MockBackend


def _channels(n: int) -> tuple[str, ...]:
    tag = uuid.uuid4().hex[:6]
    return tuple(f"bench-{tag}-{i}" for i in range(n))


def _timed(fn: Callable[[], None], ticks: int) -> np.ndarray:
    for _ in range(min(50, ticks)):  # warm up
        fn()
    out = np.empty(ticks)
    for k in range(ticks):
        t0 = time.perf_counter()
        fn()
        out[k] = time.perf_counter() - t0
    return out * 1e6


def _echo(channel: str, stop: threading.Event, canned: dict[int, bytes] | None = None) -> None:
    """Answer every frame at once: its own data echoed, or the canned reply for its id."""
    with can.Bus(interface="virtual", channel=channel) as bus:
        while not stop.is_set():
            msg = bus.recv(timeout=0.05)
            if msg is not None:
                data = msg.data if canned is None else canned[msg.arbitration_id]
                bus.send(can.Message(arbitration_id=0, data=data, is_extended_id=False))


def _responders(channels: tuple[str, ...], canned: list[dict[int, bytes]] | None = None
                ) -> tuple[threading.Event, list[threading.Thread]]:
    stop = threading.Event()
    threads = [threading.Thread(target=_echo, args=(ch, stop, canned[b] if canned else None),
                                daemon=True) for b, ch in enumerate(channels)]
    for t in threads:
        t.start()
    time.sleep(0.1)  # responders joined their buses
    return stop, threads


def baseline(ticks: int, split: list[int]) -> np.ndarray:
    """Bare python-can: ``split[b]`` frames out on bus b, each echoed back."""
    channels = _channels(len(split))
    stop, threads = _responders(channels)
    buses = [can.Bus(interface="virtual", channel=ch) for ch in channels]
    msgs = [[can.Message(arbitration_id=i + 1, data=bytearray(8), is_extended_id=False)
             for i in range(n)] for n in split]

    def tick() -> None:
        for bus, ms in zip(buses, msgs, strict=True):
            for m in ms:
                bus.send(m)
        for bus, ms in zip(buses, msgs, strict=True):
            for _ in ms:
                if bus.recv(timeout=1.0) is None:
                    raise RuntimeError("baseline responder did not answer")

    try:
        return _timed(tick, ticks)
    finally:
        stop.set()
        for t in threads:
            t.join()
        for bus in buses:
            bus.shutdown()


def host_cost(ticks: int) -> np.ndarray:
    """``CanBackend.write_command`` against responders that answer each id with a canned,
    valid reply (no physics, no decoding): the host side of an exchange alone."""
    robot = load_robot_config()
    can_map = load_can_map(robot)
    canned = [{m.can_id: codec.encode_reply(m.ranges, codec.MitReply(
        m.can_id, float(robot.default_q[m.joint_index]), 0.0, 0.0, 35, 0))
        for m in can_map.motors_on(lg)} for lg in can_map.channels]
    channels = _channels(4)
    stop, threads = _responders(channels, canned)
    hold = JointCommand.position(robot, robot.default_q)
    try:
        with create_backend("can", robot, channels=channels) as backend:
            return _timed(lambda: backend.write_command(hold), ticks)
    finally:
        stop.set()
        for t in threads:
            t.join()


def can_costs(ticks: int) -> dict[str, np.ndarray]:
    robot = load_robot_config()
    hold = JointCommand.position(robot, robot.default_q)
    out: dict[str, np.ndarray] = {"can: one exchange, canned replies (host side only)":
                                  host_cost(ticks)}
    channels = _channels(4)
    with MotorBank(robot, MockBackend(robot), channels=channels), \
            create_backend("can", robot, channels=channels, state_max_age_s=0.0) as rt:
        # state_max_age_s 0: every read polls, as at 50 Hz where a read comes 20 ms after a write
        out["can: one exchange (write_command)"] = _timed(lambda: rt.write_command(hold), ticks)

        def rt_tick() -> None:
            rt.read_state()
            rt.write_command(hold)

        out["can: real-time tick (poll + write)"] = _timed(rt_tick, ticks)
    with create_backend("can", robot, lockstep=True, emulator="mock",
                        channels=_channels(4)) as ls:

        def ls_tick() -> None:
            ls.write_command(hold)
            ls.advance(robot.control_dt_s)
            ls.read_state()

        out["can: lockstep tick (write + SYNC + read)"] = _timed(ls_tick, ticks)
    return out


def closed_loop(seconds: float) -> dict[str, float]:
    robot = load_robot_config()
    hold = JointCommand.position(robot, robot.default_q)
    n = round(seconds / robot.control_dt_s)

    def run(backend) -> tuple[np.ndarray, np.ndarray, float]:
        qs, dqs = [], []
        t0 = time.perf_counter()
        with backend:
            for _ in range(n):
                backend.write_command(hold)
                backend.advance(robot.control_dt_s)
                s = backend.read_state()
                qs.append(s.q_rad)
                dqs.append(s.dq_rad_s)
        return np.array(qs), np.array(dqs), time.perf_counter() - t0

    q_c, dq_c, t_c = run(create_backend("can", robot, lockstep=True, emulator="mujoco",
                                        channels=_channels(4)))
    q_d, dq_d, t_d = run(create_backend("mujoco", robot))
    # the direct emulator driven with what the motors decode
    hold = decoded_by_motors(robot, load_can_map(robot), hold)
    q_q, dq_q, _ = run(create_backend("mujoco", robot))
    return {"max |Δq| rad": float(np.abs(q_c - q_d).max()),
            "final |Δq| rad": float(np.abs(q_c[-1] - q_d[-1]).max()),
            "max |Δdq| rad/s": float(np.abs(dq_c - dq_d).max()),
            "vs decoded command: max |Δq| rad": float(np.abs(q_c - q_q).max()),
            "vs decoded command: max |Δdq| rad/s": float(np.abs(dq_c - dq_q).max()),
            "wall s (can)": t_c, "wall s (direct)": t_d}


def faults() -> list[str]:
    """Inject each bank fault into a lockstep loop; what the next state and the supervisor
    say."""
    from rbfm_sdk.runtime.safety import Supervisor

    robot = load_robot_config()
    hold = JointCommand.position(robot, robot.default_q)
    cases = [(BankFault.SILENT, {"joint": "left_knee_joint"}),
             (BankFault.SHORT_REPLY, {"joint": "right_elbow_joint"}),
             (BankFault.WRONG_ID, {"joint": "right_elbow_joint"}),
             (BankFault.BAD_POSITION, {"joint": "right_elbow_joint"}),
             (BankFault.MOTOR_ERROR, {"joint": "waist_yaw_joint"}),
             (BankFault.ERROR_FRAME, {"channel": 2}), (BankFault.BUS_OFF, {"channel": 1})]
    lines = []
    for fault, where in cases:
        with create_backend("can", robot, lockstep=True, emulator="mock", reply_timeout_s=0.1,
                            channels=_channels(4)) as backend:
            sup = Supervisor(robot)
            backend.write_command(hold)
            backend.advance(robot.control_dt_s)
            sup.check_state(backend.read_state(), backend.clock_s())
            if "channel" in where:
                where = {"channel": backend.channels[where["channel"]]}
            backend.bank.inject(fault, **where)
            backend.write_command(hold)
            backend.advance(robot.control_dt_s)
            s = backend.read_state()
            sup.check_state(s, backend.clock_s())
            lines.append(f"{fault.value:13s} faults={s.faults!r} joints={s.fault_joints} "
                         f"supervisor={sup.mode.name} | {'; '.join(backend.fault_messages)}")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=1000)
    p.add_argument("--closed-loop-s", type=float, default=0.0)
    p.add_argument("--faults", action="store_true", help="also print the fault-injection results")
    args = p.parse_args()
    robot = load_robot_config()
    can_map = load_can_map(robot)
    split = [len(can_map.motors_on(ch)) for ch in can_map.channels]
    rows = {"baseline: bare python-can, 29 echoes on 1 bus": baseline(args.ticks, [29]),
            f"baseline: bare python-can, 29 echoes on 4 buses {split}": baseline(args.ticks,
                                                                                 split)}
    rows.update(can_costs(args.ticks))
    base = float(np.median(rows[next(iter(rows))]))
    print(f"CAN tick cost, {robot.n_joints} motors, python-can {can.__version__} virtual, "
          f"{args.ticks} ticks (µs)")
    print(f"{'':58s} {'median':>8s} {'p90':>8s} {'x base':>7s}")
    for name, t in rows.items():
        med = float(np.median(t))
        print(f"{name:58s} {med:8.0f} {np.percentile(t, 90):8.0f} {med / base:7.2f}")
    wire = max(split) * 2 * BITS_PER_FRAME / 1e6
    load = can_map.bus_load(2 / robot.control_dt_s)
    print(f"wire time per exchange on the busiest 1 Mbit/s bus ({max(split)} motors): "
          f"{wire * 1e3:.2f} ms; bus load at 50 Hz x 2 exchanges: "
          + ", ".join(f"{k} {v:.0%}" for k, v in load.items()))
    if args.faults:
        print("fault injection (mock physics; the state after one faulty tick):")
        for line in faults():
            print("  " + line)
    if args.closed_loop_s > 0:
        res = closed_loop(args.closed_loop_s)
        print(f"closed loop, hold the default pose {args.closed_loop_s:g} s, MuJoCo over CAN vs "
              "direct: " + ", ".join(f"{k} {v:.3g}" for k, v in res.items()))


if __name__ == "__main__":
    main()
