"""``run.mcap``: the crash-safe run recording (:mod:`rbfm_sdk.runtime.recording`) and
``rbfm-sdk report``, with real MuJoCo, real files and a real ``rbfm-sdk run`` killed by
SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader

from rbfm_sdk.cli import main
from rbfm_sdk.runtime.recording import (
    COMMANDS_TOPIC,
    EVENTS_TOPIC,
    PLANNER_TOPIC,
    TICK_TOPIC,
    McapRecording,
    read_recording,
)
from rbfm_sdk.runtime.runner import RunConfig, Runtime
from rbfm_sdk.runtime.safety import Mode
from rbfm_sdk.runtime.telemetry import RunRecorder
from tests.fixtures.models import write_fixture_models

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("recording_models"), robot)


def _check(schema: dict, value) -> None:
    """The subset of JSON schema the recording's schemas use (type, items, min/maxItems,
    required, properties)."""
    kinds = schema.get("type")
    kinds = [kinds] if isinstance(kinds, str) else kinds
    py = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
          "integer": int, "number": (int, float)}
    if kinds is not None:
        assert any(isinstance(value, py[k]) and not (k in ("integer", "number")
                                                     and isinstance(value, bool))
                   for k in kinds), (schema, value)
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, key
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                _check(sub, value[key])
    if isinstance(value, list):
        assert schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", len(value))
        for item in value:
            _check(schema.get("items", {}), item)


def _arrays_from_messages(ticks: list[dict], like: dict[str, np.ndarray]) -> dict:
    out = {}
    for k, v in like.items():
        rows = [t[k] if t[k] is not None else [None] * v.shape[1] for t in ticks]
        out[k] = np.array(rows, dtype=np.float64 if v.dtype.kind == "f" else v.dtype)
    return out


# --------------------------------------------------------------------------- (a) lockstep


def test_a_lockstep_mujoco_run_records_every_tick_and_event_in_run_mcap(robot, models,
                                                                        tmp_path):
    """The standard reader on the finished file: one /tick message per row of ticks.npz,
    equal to it field by field (exactly, NaN where no reference), every event of
    events.jsonl on its channel in order, the schemas jsonschema, the config and the run's
    end in the metadata; the report rebuilds the same summary from it."""
    out = tmp_path / "run"
    cfg = RunConfig(hal="mujoco", lockstep=True, worker="thread", duration_s=2.0,
                    script="0:wave right hand;0.8:raise both arms", out_dir=str(out))
    with Runtime(cfg, models, robot=robot) as rt:
        summary = rt.run()
    npz = dict(np.load(out / "ticks.npz"))
    assert summary["recording"]["ticks_dropped"] == 0
    assert summary["recording"]["ticks_written"] == summary["ticks"] == len(npz["tick"]) > 90
    assert summary["recording"]["closed_cleanly"] and summary["recording"]["error"] is None

    by_topic: dict[str, list] = {}
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s is not None and s.statistics.message_count > len(npz["tick"])
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            msg = json.loads(message.data)
            _check(json.loads(schema.data), msg)
            by_topic.setdefault(channel.topic, []).append((message.log_time, msg))
        meta = {m.name: {k: json.loads(v) for k, v in m.metadata.items()}
                for m in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
    ticks = [m for _, m in by_topic[TICK_TOPIC]]
    assert [t["row"] for t in ticks] == list(range(len(npz["tick"])))
    got = _arrays_from_messages(ticks, npz)
    for k, v in npz.items():
        assert got[k].dtype == v.dtype, k
        np.testing.assert_array_equal(got[k], v, err_msg=k)
    assert np.isnan(npz["reference"][0]).all() and ticks[0]["reference"] is None
    assert [t["mode_name"] for t in ticks] == [Mode(m).name for m in npz["mode"]]
    assert ticks[-1]["mode_name"] == "DAMPING" and "ACTIVE" in {t["mode_name"] for t in ticks}
    # log_time: the tick's start, Unix ns, 20 ms apart in wall time only as fast as it ran
    log_t = np.array([t for t, _ in by_topic[TICK_TOPIC]])
    assert np.all(np.diff(log_t) > 0) and abs(log_t[-1] / 1e9 - time.time()) < 120

    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    replies = [e for e in events if e["kind"] == "replan"]
    commands = [e for e in events if e["kind"] == "command"]
    assert len(replies) >= 3 and len(commands) == 2
    assert [m for _, m in by_topic[PLANNER_TOPIC]] == replies
    assert [m for _, m in by_topic[COMMANDS_TOPIC]] == commands
    assert [m for _, m in by_topic[EVENTS_TOPIC]] == [
        e for e in events if e["kind"] not in ("replan", "command")]
    assert read_recording(out / "run.mcap").events == events  # merged back in emit order

    assert meta["run"]["config"]["hal"] == "mujoco" and meta["run"]["dt_s"] == 0.02
    assert meta["run"]["config"]["script"] == cfg.script
    assert meta["run_end"]["extra"]["final_mode"] == summary["final_mode"] == "DAMPING"
    assert meta["run_end"]["recording"]["ticks_written"] == len(npz["tick"])
    assert attachments == []  # fixture models: no bundle manifest to attach

    rc = main(["report", str(out), "--out", str(tmp_path / "rebuilt")])
    assert rc == 0
    rebuilt = json.loads((tmp_path / "rebuilt" / "summary.json").read_text())
    original = json.loads((out / "summary.json").read_text())
    assert {k: v for k, v in rebuilt.items() if k != "recording"} == \
        {k: v for k, v in original.items() if k != "recording"}
    assert rebuilt["recording"]["complete"] is True and rebuilt["recording"]["rows_missing"] == 0
    again = np.load(tmp_path / "rebuilt" / "ticks.npz")
    for k, v in npz.items():
        np.testing.assert_array_equal(again[k], v, err_msg=k)
    assert (tmp_path / "rebuilt" / "timing.png").stat().st_size > 10_000


def test_a_bundle_run_attaches_its_manifest_and_hashes(robot, tmp_path):
    """Through the CLI with a real (tiny) bundle: the manifest is attached and the run
    metadata pins the manifest's and every model file's sha256."""
    from rbfm_sdk.bundle import sha256_file
    from tests.test_export import make_tiny_bundle

    bundle = tmp_path / "bundle"
    make_tiny_bundle(robot, bundle)
    out = tmp_path / "run"
    main(["run", "--bundle", str(bundle), "--worker", "thread", "--no-listen", "--out",
          str(out), "--hal", "mock", "--lockstep", "--duration", "0.5"])
    r = read_recording(out / "run.mcap")
    assert r.complete and r.attachments == ["bundle/manifest.json"]
    b = r.metadata["run"]["bundle"]
    assert b["manifest_sha256"] == sha256_file(bundle / "manifest.json")
    assert b["files"] == {n: sha256_file(bundle / n) for n in ("planner.pt", "tracker.pt")}
    assert len(r.ticks) == json.loads((out / "summary.json").read_text())["ticks"]


# --------------------------------------------------------------------------- (b) SIGKILL


def test_a_real_time_run_killed_by_sigkill_leaves_a_readable_recording(tmp_path):
    """``rbfm-sdk run --hal mujoco --realtime`` (the RL expert standing, the emulator in its
    own process) in its own process, SIGKILLed 5 s into its loop: mcap's standard
    (streaming) reader reads the file up to its last flushed chunk, every row from the first
    is there up to at most 1 s before the kill, and ``rbfm-sdk report`` rebuilds ticks.npz,
    summary.json and timing.png from it. The robot YAML is the shipped one with a stale-state
    limit of 1 s instead of 0.1 s: on a loaded 2-core machine the emulator process, pinned
    beside other work, went 0.12 s without publishing in the first ticks of 3 of 3 runs and
    the run ended in damping before anything could be killed."""
    out = tmp_path / "run"
    shipped = (ROOT / "firmware_configs" / "g1_29dof.yaml").read_text()
    assert "  stale_state_s: 0.1 " in shipped
    robot_yaml = tmp_path / "g1_tolerant.yaml"
    robot_yaml.write_text(shipped.replace("  stale_state_s: 0.1 ", "  stale_state_s: 1.0 "))
    cli = Path(sys.executable).with_name("rbfm-sdk")
    proc = subprocess.Popen(
        [str(cli), "run", "--hal", "mujoco", "--realtime", "--robot", str(robot_yaml),
         "--policy", "holosoma-loco", "--no-listen", "--duration", "120", "--out", str(out)],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "run.mcap").is_file() and read_recording(out / "run.mcap").ticks:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read().decode()[-3000:] if proc.stderr else ""
        first = read_recording(out / "run.mcap").ticks[0]
        time.sleep(max(0.0, first["t_wall_s"] + 5.0 - time.monotonic()))
        assert proc.poll() is None, "the run ended before the kill"
        t_kill = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
        if proc.stderr is not None:
            proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()  # nothing was written at the end

    ticks, error = [], None
    with open(out / "run.mcap", "rb") as f:  # the standard reader, front to back
        try:
            for _, channel, message in NonSeekingReader(f, validate_crcs=True).iter_messages(
                    log_time_order=False):
                if channel.topic == TICK_TOPIC:
                    ticks.append((message.log_time, json.loads(message.data)))
        except Exception as exc:  # where the file stops: the chunk being written
            error = exc
    assert error is not None  # no summary section: the file was cut short
    rows = [m["row"] for _, m in ticks]
    assert rows == list(range(len(rows))) and len(rows) >= 50  # (loaded: ticks are skipped)
    assert ticks[-1][0] / 1e9 >= t_kill - 1.0, t_kill - ticks[-1][0] / 1e9
    q = np.array([m["measured"] for _, m in ticks])
    assert np.isfinite(q).all() and 0.5 < q[-1, 2] < 1.0  # the pelvis, standing

    rc = main(["report", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["recording"]["complete"] is False and s["recording"]["truncated"]
    assert s["ticks"] >= len(rows) and s["recording"]["rows_missing"] == 0
    npz = np.load(out / "ticks.npz")
    np.testing.assert_array_equal(npz["tick"][: len(rows)], [m["tick"] for _, m in ticks])
    assert s["meta"]["hal"] == "mujoco" and s["meta"]["lockstep"] is False
    assert (out / "timing.png").stat().st_size > 10_000
    assert (out / "events.jsonl").read_text().count('"kind": "state"') >= 1


# --------------------------------------------------------------------------- (c) slow writer


def _slow_writer(monkeypatch, delay_s: float) -> None:
    write = McapRecording._write

    def slow(self, item):
        time.sleep(delay_s)
        write(self, item)

    monkeypatch.setattr(McapRecording, "_write", slow)


def test_a_writer_that_falls_behind_drops_and_counts_and_never_blocks_the_tick(
        monkeypatch, tmp_path):
    """A writer taking 50 ms a message behind a queue of 16: 300 rows recorded back to
    back; no record() call waits for it (a blocking put would take 50 ms), the dropped
    rows are counted, the file holds exactly the others, each equal to its row."""
    _slow_writer(monkeypatch, 0.05)
    rec = RunRecorder(tmp_path, dt_s=0.02, capacity=8)
    rec.start_recording({"test": True}, queue_size=16, flush_s=0.2)
    rng = np.random.default_rng(0)
    took = []
    for k in range(300):
        t = time.perf_counter()
        rec.record(tick=k, t_wall_s=time.monotonic(), mode=4, lateness_s=1e-4 * k,
                   compute_s=3e-3, tracker_s=2e-3, measured=rng.standard_normal(36),
                   reference=None if k % 7 == 0 else rng.standard_normal(36),
                   command_q=rng.standard_normal(29), remaining=30 - k % 30, cmd_seq=k // 50,
                   n_predictions=1, clamped=0)
        took.append(time.perf_counter() - t)
    # a put that waited for the writer would hold each of the ~284 rows past the queue's 16
    # for ~50 ms (> 14 s in all); the preempted outliers of a loaded machine are not that
    assert np.median(took) < 1e-3 and sum(took) < 2.0, (np.median(took), sum(took))
    summary = rec.finish(plot=False)
    r = summary["recording"]
    assert r["ticks_dropped"] > 200 and r["ticks_written"] + r["ticks_dropped"] == 300
    assert r["closed_cleanly"]
    got = read_recording(tmp_path / "run.mcap")
    assert got.complete and [t["row"] for t in got.ticks] == sorted(t["row"] for t in got.ticks)
    assert len(got.ticks) == r["ticks_written"] >= 16
    a = rec.arrays()
    assert len(a["tick"]) == 300  # ticks.npz keeps every row
    for t in got.ticks:
        i = t["row"]
        np.testing.assert_array_equal(t["measured"], a["measured"][i])
        assert (t["reference"] is None) == (i % 7 == 0)


def test_a_slow_writer_in_a_running_loop_costs_rows_of_the_recording_only(
        monkeypatch, robot, models, tmp_path):
    """The same through the control loop (mock HAL, lockstep: ticks as fast as the CPU
    goes): every tick is in ticks.npz, the recording lost rows and says how many; the report
    of the recording sees the same gap."""
    from rbfm_sdk.hal.mock import MockBackend

    _slow_writer(monkeypatch, 0.02)
    original = RunRecorder.start_recording

    def small_queue(self, run_meta=None, **kw):
        original(self, run_meta, **{**kw, "queue_size": 8})

    monkeypatch.setattr(RunRecorder, "start_recording", small_queue)
    out = tmp_path / "run"
    cfg = RunConfig(hal="mock", worker="thread", duration_s=2.0, text="wave right hand",
                    out_dir=str(out))
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        s = rt.run()
    rec = s["recording"]
    assert rec["ticks_dropped"] > 0 and rec["ticks_written"] + rec["ticks_dropped"] == s["ticks"]
    assert len(np.load(out / "ticks.npz")["tick"]) == s["ticks"]
    rc = main(["report", str(out), "--out", str(tmp_path / "rebuilt"), "--no-plot"])
    assert rc == 0
    rebuilt = json.loads((tmp_path / "rebuilt" / "summary.json").read_text())
    assert rebuilt["ticks"] == rec["ticks_written"]
    assert rebuilt["recording"]["ticks_read"] == rec["ticks_written"]
    last_row = rec["ticks_written"] + rebuilt["recording"]["rows_missing"] - 1
    assert rebuilt["recording"]["rows_missing"] <= rec["ticks_dropped"]
    assert last_row < s["ticks"]


def test_report_refuses_a_directory_without_a_recording(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "run.mcap" in capsys.readouterr().err
