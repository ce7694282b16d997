"""``rbfm-sdk replay``: a recorded run re-run from its recorded inputs, compared tick by tick.

The inputs of a run are all in its ``run.mcap`` (:mod:`rbfm_sdk.runtime.recording`): the
``run`` metadata record holds the :class:`~rbfm_sdk.runtime.runner.RunConfig` (script,
pushes, seeds, localisation, duration, ...), the bundle it ran (where, its manifest's and
files' sha256, the engine) and the ``/commands`` channel the commands applied, each at its
tick, those that came live (``rbfm-sdk send``) marked ``live``. :func:`replay_run` rebuilds
the configuration (an unknown field is an error that names it: the recording is from
another version of the SDK), refuses a bundle whose files no longer hash as recorded
(naming the file), and runs it through the same :class:`~rbfm_sdk.runtime.runner.Runtime`
and control loop as every run, in lockstep, with no command channel: the live commands are
re-applied at the ticks they were applied at
(:meth:`~rbfm_sdk.runtime.commands.CommandState.inject`). It then compares the replay's
per-tick ``measured`` states and ``command_q`` with the recorded ones, tick by tick.

A lockstep run on the same machine (same SDK, libraries and CPU) replays bit for bit: the
emulator steps in simulated time, the planner's noise is seeded per request (``seed +
request``), lockstep localisation is in-process and seeded, and the loop waits for the
planner's reply at its modelled arrival tick. What can still make a lockstep run differ is
wall-clock dependent and the report names it from the recording: a measured planner latency
(``--latency-ticks measured``: ticks from compute time) and a planner reply later than
``ReplanConfig.timeout_s`` of wall time (a failure, then a retry).

A real-time run is replayed the same way, in lockstep, with its inputs at their recorded
ticks (scripted and live commands, pushes, the stop); its ticks went with the wall clock
(planner replies on arrival, localisation over loopback TCP, skipped ticks), so the
differences measure how sensitive the run was to its timing, not a fault of the replay.

A recording cut short (SIGKILL, power loss) replays up to its last recorded tick, and
only what was recorded is compared.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk.bundle import sha256_file
from rbfm_sdk.errors import BundleError, ConfigError
from rbfm_sdk.models import config_io
from rbfm_sdk.runtime.commands import Command, command_from_fields
from rbfm_sdk.runtime.recording import Recording, read_recording

REPLAY_JSON = "replay.json"
SIMULATED_HALS = ("mujoco", "mock", "can")  # can: the emulated motor bank (virtual bus)
STOPS = ("duration reached", "interrupted")  # stop reasons re-applied at their tick


@dataclass
class ReplayPlan:
    """What :func:`plan_replay` read from a recording: the configuration to run (lockstep,
    no command channel, writing ``out_dir``), the commands to re-apply ``(tick, command)``,
    where the bundle is, and notes for the report."""

    config: Any  # RunConfig
    recorded: Any  # the RunConfig as recorded
    commands: list[tuple[int, Command]]
    bundle: str | None
    models: dict[str, Any] | None
    realtime: bool
    recording: Recording
    dt_s: float
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------- configuration


def config_from_dict(data: Any) -> Any:
    """The :class:`~rbfm_sdk.runtime.runner.RunConfig` of its recorded
    ``dataclasses.asdict`` form (:func:`rbfm_sdk.models.config_io.config_from_dict`);
    :class:`ConfigError` names an unknown or invalid field."""
    import rbfm_sdk.runtime.runner as runner
    from rbfm_sdk.localization.emulator import Dropout
    from rbfm_sdk.runtime.reaching import ReachingConfig

    localns = {**vars(runner), "ReachingConfig": ReachingConfig, "Dropout": Dropout}
    try:
        return config_io.config_from_dict(runner.RunConfig, data, "recorded RunConfig",
                                          localns=localns)
    except ConfigError as exc:
        raise ConfigError(f"{exc} (recorded by another version of rbfm-sdk?)") from None


# ---------------------------------------------------------------------- bundle


def check_bundle(recorded: dict[str, Any], path: str | Path) -> Path:
    """The bundle at ``path`` as recorded: its ``manifest.json`` and every file the run's
    manifest pinned hash as they did then. :class:`BundleError` names the files that differ
    or are missing."""
    p = Path(path)
    manifest = p / "manifest.json"
    if not manifest.is_file():
        raise BundleError(f"bundle {p}: manifest.json missing (the run used the bundle "
                          f"recorded at {recorded.get('path')}; pass --bundle DIR if it "
                          f"moved)")
    changed: list[str] = []
    if hashlib.sha256(manifest.read_bytes()).hexdigest() != recorded.get("manifest_sha256"):
        changed.append("manifest.json")
    missing: list[str] = []
    for name, sha in sorted((recorded.get("files") or {}).items()):
        f = p / name
        if not f.is_file():
            missing.append(name)
        elif sha256_file(f) != sha:
            changed.append(name)
    if missing or changed:
        what = "; ".join(s for s in (
            f"changed since the run (sha256 differs): {', '.join(changed)}" if changed else "",
            f"missing: {', '.join(missing)}" if missing else "") if s)
        raise BundleError(f"bundle {p}: {what}. A replay runs the models the run ran: "
                          f"restore the bundle (or pass --bundle DIR to where it is)")
    return p


# ---------------------------------------------------------------------- plan


def plan_replay(run_dir: str | Path, out_dir: str | Path | None = None) -> ReplayPlan:
    """Read ``run_dir/run.mcap`` and work out the replay (no model is loaded yet)."""
    run_dir = Path(run_dir)
    path = run_dir / "run.mcap"
    if not path.is_file():
        raise ConfigError(f"{path}: no such recording (a run directory has run.mcap; runs "
                          f"before recordings existed cannot be replayed)")
    recording = read_recording(path)
    run = recording.metadata.get("run")
    if run is None:
        raise ConfigError(f"{path}: not a run recording (no 'run' metadata record): "
                          f"{recording.truncated or 'empty'}")
    if "config" not in run:
        raise ConfigError(f"{path}: the 'run' metadata record holds no 'config'")
    recorded = config_from_dict(run["config"])
    dt = float(run.get("dt_s", 0.02))
    notes: list[str] = []
    realtime = not recorded.lockstep
    bus = recorded.hal_options.get("interface", "virtual")
    if recorded.hal not in SIMULATED_HALS or (recorded.hal == "can" and bus != "virtual"):
        raise ConfigError(f"{path}: the run drove real hardware (--hal {recorded.hal}); a "
                          f"replay steps a simulated backend in lockstep")
    events = recording.events
    ticks = [int(t["tick"]) for t in recording.ticks]
    if not recording.complete:
        notes.append(f"the recording was cut short ({recording.truncated or 'no summary'}):"
                     f" replayed and compared up to its last recorded tick "
                     f"({ticks[-1] if ticks else 'none'})")

    commands: list[tuple[int, Command]] = []
    untagged = 0
    for e in events:
        if e.get("kind") != "command":
            continue
        if "applied" not in e:
            untagged += 1
            continue
        for a in e["applied"]:
            if a.get("live") or realtime:
                commands.append((int(e["tick"]), command_from_fields(a)))
    if untagged and recorded.port is not None:
        notes.append(f"{untagged} command event(s) recorded before rbfm-sdk recorded which "
                     f"commands came live: live commands, if any, are not re-applied")

    changes: dict[str, Any] = {"lockstep": True, "port": None, "video": None,
                               "out_dir": str(Path(out_dir) if out_dir is not None
                                              else run_dir / "replay")}
    if recorded.video:
        notes.append("the run's video is not rendered again")
    opts = dict(recorded.hal_options)
    if recorded.hal == "mujoco":
        opts["lockstep"] = True
    changes["hal_options"] = opts
    stop = next((e for e in events if e.get("kind") == "state"
                 and e.get("to") in ("STOPPING", "DAMPING") and e.get("reason") in STOPS), None)
    if realtime:
        changes["script"] = None  # its commands are in `commands`, at their ticks
        pushed = [int(e["tick"]) for e in events if e.get("kind") == "push"]
        order = sorted(recorded.pushes, key=lambda p: p.t_s)  # the loop's order
        changes["pushes"] = tuple(dataclasses.replace(p, t_s=_tick_time(k, dt))
                                  for p, k in zip(order, pushed, strict=False))
        if len(pushed) < len(order):
            notes.append(f"{len(order) - len(pushed)} push(es) of the config never happened "
                         f"in the run: not replayed")
    if stop is not None and (realtime or stop["reason"] == "interrupted"):
        # the stop at its recorded tick (a lockstep run's duration stops it there anyway)
        changes["duration_s"] = max(_tick_time(int(stop["tick"]), dt), 1e-9)
    if not recording.complete and ticks:
        # stop two ticks after the last recorded one: the compared ticks run as they did
        changes["duration_s"] = min(changes.get("duration_s", recorded.duration_s),
                                    (ticks[-1] + 1.5) * dt)
    if recorded.replan.lockstep_latency_ticks is None:
        notes.append("the planner latency is measured (--latency-ticks measured): its ticks "
                     "come from wall-clock compute time, so the replay may differ")
    timeouts = [e for e in events if e.get("kind") == "planner_failure"
                and "no reply within" in str(e.get("detail", ""))]
    if timeouts and not realtime:
        notes.append(f"the run had {len(timeouts)} planner timeout(s) (wall time: "
                     f"{timeouts[0]['detail']}, first at tick {timeouts[0]['tick']}): "
                     f"wall-clock dependent, the replay may differ")
    config = dataclasses.replace(recorded, **changes)
    bundle = run.get("bundle")
    return ReplayPlan(config=config, recorded=recorded, commands=commands,
                      bundle=None if bundle is None else bundle.get("path"),
                      models=run.get("models"), realtime=realtime, recording=recording,
                      dt_s=dt, notes=notes)


def _tick_time(k: int, dt: float) -> float:
    """A run time that the lockstep clock (simulated time ``k·dt`` at tick ``k``, up to
    rounding) first reaches at tick ``k``."""
    return max(0.0, (k - 0.5) * dt)


# ---------------------------------------------------------------------- comparison


def _recorded_arrays(recording: Recording) -> dict[str, np.ndarray]:
    t = recording.ticks
    def rows(name: str) -> np.ndarray:
        return np.array([[np.nan if x is None else x for x in r[name]] for r in t],
                        dtype=np.float64).reshape(len(t), -1)
    return {"tick": np.array([int(r["tick"]) for r in t], dtype=np.int64),
            "measured": rows("measured"), "command_q": rows("command_q")}


def compare(recorded: dict[str, np.ndarray], replayed: dict[str, np.ndarray], *,
            through_tick: int | None = None) -> dict[str, Any]:
    """Per-tick ``measured`` and ``command_q`` of the replay against the recording, matched
    by tick index (``through_tick``: compare no later tick). ``first_diff_tick``: the first
    tick where a value differs or that only one of them has; NaN equals NaN."""
    rt, pt = recorded["tick"], replayed["tick"]
    if through_tick is not None:
        pt = pt[pt <= through_tick]
    common, ri, pi = np.intersect1d(rt, pt, assume_unique=True, return_indices=True)
    out: dict[str, Any] = {"ticks_recorded": int(len(rt)), "ticks_replayed": int(len(pt)),
                           "ticks_compared": int(len(common))}
    first: list[int] = []
    for name in ("measured", "command_q"):
        a, b = recorded[name][ri], replayed[name][pi]
        same = (a == b) | (np.isnan(a) & np.isnan(b))
        diff = np.where(same, 0.0, np.abs(a - b))
        diff[~same & np.isnan(diff)] = np.inf  # NaN on one side only
        bad = np.flatnonzero(~same.all(axis=1))
        out[name] = {"max_abs_diff": float(diff.max()) if diff.size else 0.0,
                     "first_diff_tick": int(common[bad[0]]) if bad.size else None,
                     "ticks_differing": int(bad.size),
                     "bit_identical": bool(not bad.size)}
        if bad.size:
            first.append(int(common[bad[0]]))
    only_recorded, only_replayed = np.setdiff1d(rt, pt), np.setdiff1d(pt, rt)
    out["ticks_only_recorded"] = int(len(only_recorded))
    out["ticks_only_replayed"] = int(len(only_replayed))
    for extra in (only_recorded, only_replayed):
        if len(extra):
            first.append(int(extra[0]))
    out["first_diff_tick"] = min(first) if first else None
    out["max_abs_diff"] = max(out["measured"]["max_abs_diff"], out["command_q"]["max_abs_diff"])
    out["bit_identical"] = bool(len(common) > 0 and not first)
    return out


def _command_ticks(events: list[dict[str, Any]]) -> list[tuple[int, str | None]]:
    return [(int(e["tick"]), e.get("text")) for e in events if e.get("kind") == "command"]


# ---------------------------------------------------------------------- replay


def replay_run(run_dir: str | Path, out_dir: str | Path | None = None, *,
               bundle: str | Path | None = None, models: Any = None,
               robot: Any = None) -> dict[str, Any]:
    """Replay ``run_dir`` into ``out_dir`` (default ``run_dir/replay``) and write
    ``replay.json`` there; returns its content. ``bundle``: where the run's bundle is now
    (default: where it was); ``models``/``robot``: given ones instead (a run whose models
    were no bundle, e.g. the tests' fixtures), not checked against the recording."""
    from rbfm_sdk.runtime.runner import BundleModels, Runtime

    plan = plan_replay(run_dir, out_dir)
    cfg = plan.config
    bundle_check: dict[str, Any] | None = None
    if models is None and cfg.policy is None:  # --reference: the bundle's tracker tracks
        run = plan.recording.metadata["run"]
        recorded = run.get("bundle")
        if recorded is None:
            kind = (run.get("meta") or {}).get("models")
            raise BundleError(f"{Path(run_dir) / 'run.mcap'}: the run's models ({kind}) were "
                              f"no bundle: nothing to reload; replay it from Python with "
                              f"replay_run(..., models=...)")
        where = check_bundle(recorded, bundle if bundle is not None else recorded["path"])
        m = plan.models or {}
        if not m:
            plan.notes.append("the recording does not say which engine ran the bundle "
                              "(recorded before rbfm-sdk recorded it): engine auto")
        models = BundleModels(path=str(where), robot=m.get("robot", "g1_29dof"),
                              engine=m.get("engine") or "auto",
                              preload_text=bool(m.get("preload_text", True)))
        bundle_check = {"path": str(where), "manifest_sha256": recorded["manifest_sha256"],
                        "files_checked": sorted(recorded.get("files") or {}),
                        "engine": models.engine}
    with Runtime(cfg, models, robot=robot) as rt:
        assert rt.loop is not None
        for tick, command in plan.commands:
            rt.loop.commands.inject(tick, command)
        rt.run()
        replayed = {k: v.copy() for k, v in rt.recorder.arrays().items()}
        events = list(rt.recorder.events)
    rec_arrays = _recorded_arrays(plan.recording)
    last = int(rec_arrays["tick"][-1]) if len(rec_arrays["tick"]) else None
    truncated = not plan.recording.complete
    comparison = compare(rec_arrays, replayed, through_tick=last if truncated else None)
    rows = [int(t["row"]) for t in plan.recording.ticks]
    dropped = (rows[-1] + 1 - len(rows)) if rows else 0
    if dropped:
        plan.notes.append(f"{dropped} row(s) were dropped from the recording while it was "
                          f"written: those ticks are not compared")
        comparison["ticks_only_replayed"] = max(0, comparison["ticks_only_replayed"] - dropped)
    rec_cmds = _command_ticks(plan.recording.events)
    rep_cmds = _command_ticks(events)
    if truncated and last is not None:
        rep_cmds = [c for c in rep_cmds if c[0] <= last]
    comparison["commands_at_recorded_ticks"] = rec_cmds == rep_cmds
    identical = comparison["bit_identical"]
    if plan.realtime:
        verdict = ("real-time run replayed in lockstep: the differences measure how "
                   "sensitive the run was to its timing (planner replies on arrival, "
                   "localisation over TCP, skipped ticks), not a fault of the replay")
        exit_code = 0
    else:
        verdict = "bit-identical" if identical else "DIFFERENT from the recording"
        exit_code = 0 if identical else 1
    result = {
        "run_dir": str(run_dir), "replay_dir": cfg.out_dir,
        "recorded_mode": "realtime" if plan.realtime else "lockstep",
        "recording": {"complete": plan.recording.complete,
                      "truncated": plan.recording.truncated, "ticks_read": len(rows),
                      "rows_missing": dropped},
        "bundle": bundle_check,
        "inputs": {"duration_s": cfg.duration_s, "script": cfg.script,
                   "pushes": [dataclasses.asdict(p) for p in cfg.pushes],
                   "commands_reapplied": [{"tick": k, "text": c.text,
                                           "target": c.target_w, "cmd_vel": c.cmd_vel,
                                           "clear": list(c.clear), "stop": c.stop}
                                          for k, c in plan.commands]},
        "comparison": comparison, "verdict": verdict, "notes": plan.notes,
        "exit_code": exit_code,
    }
    text = json.dumps(result, indent=2, default=_json_default)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / REPLAY_JSON).write_text(text + "\n")
    return json.loads(text)  # as replay.json holds it (tuples as lists)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    return str(o)
