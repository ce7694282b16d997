"""``rbfm-sdk replay`` (:mod:`rbfm_sdk.runtime.replay`): recorded runs re-run from their
``run.mcap`` on the real MuJoCo emulator, in lockstep, and compared tick by tick — with a
script, a push and emulated localisation; with live commands over a real TCP socket; through
the CLI with a real (tiny) bundle, refused once a bundle file changes; and a recording whose
config was edited, reported as different at its first differing tick."""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rbfm_sdk.cli import main
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.runtime.commands import send_command
from rbfm_sdk.runtime.reaching import ReachingConfig
from rbfm_sdk.runtime.recording import read_recording
from rbfm_sdk.runtime.replay import REPLAY_JSON, replay_run
from rbfm_sdk.runtime.runner import Push, RunConfig, Runtime
from tests.fixtures.models import write_fixture_models
from tests.fixtures.runs import rewrite_recording

SCRIPT = "0:wave right hand;1.0:raise both arms"


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("replay_models"), robot)


@pytest.fixture(scope="module")
def scripted_run(robot, models, tmp_path_factory):
    """A lockstep MuJoCo run: a command script, a push at 1.4 s, emulated localisation."""
    out = tmp_path_factory.mktemp("replay") / "run"
    cfg = RunConfig(hal="mujoco", lockstep=True, worker="thread", duration_s=2.0,
                    script=SCRIPT, pushes=(Push(t_s=1.4, force_n=(60.0, 0.0, 0.0)),),
                    reaching=ReachingConfig(localization="emulated", seed=3),
                    out_dir=str(out))
    with Runtime(cfg, models, robot=robot) as rt:
        rt.run()
    return out


def _rewrite(src: Path, dst: Path, *, config=None, keep_bytes: int | None = None) -> None:
    """Copy the run directory ``src`` to ``dst`` with its run.mcap rewritten through mcap's
    own writer, the recorded RunConfig dict passed through ``config`` (edits in place), or
    in 16 KB chunks and then cut to its first ``keep_bytes`` (a crash). The recorder closes
    its chunks by wall time, so a cut of the file as recorded may fall inside its first
    chunk and keep no tick (a fresh-clone CI run: 0 ticks at 2/3 of the file)."""
    dst.mkdir(parents=True)
    if keep_bytes is not None:
        rewrite_recording(src / "run.mcap", dst / "whole.mcap", chunk_size=16 * 1024)
        (dst / "run.mcap").write_bytes((dst / "whole.mcap").read_bytes()[:keep_bytes])
        (dst / "whole.mcap").unlink()
        return

    def edit(name: str, data: dict[str, str]) -> None:
        if name == "run" and config is not None:
            cfg = json.loads(data["config"])
            config(cfg)
            data["config"] = json.dumps(cfg)

    rewrite_recording(src / "run.mcap", dst / "run.mcap", metadata=edit)


def test_a_scripted_lockstep_run_with_a_push_and_localisation_replays_bit_for_bit(
        robot, models, scripted_run):
    r = replay_run(scripted_run, models=models, robot=robot)
    recorded = np.load(scripted_run / "ticks.npz")
    replayed = np.load(scripted_run / "replay" / "ticks.npz")
    assert len(recorded["tick"]) > 100
    np.testing.assert_array_equal(replayed["tick"], recorded["tick"])
    assert np.array_equal(replayed["measured"], recorded["measured"])
    assert np.array_equal(replayed["command_q"], recorded["command_q"])
    c = r["comparison"]
    assert r["exit_code"] == 0 and c["bit_identical"] and c["max_abs_diff"] == 0.0
    assert c["ticks_compared"] == len(recorded["tick"]) and c["first_diff_tick"] is None
    assert c["commands_at_recorded_ticks"] and r["inputs"]["commands_reapplied"] == []
    assert json.loads((scripted_run / "replay" / REPLAY_JSON).read_text()) == r
    # the inputs did something: the robot was active, pushed, commanded twice, localised
    events = [json.loads(line) for line in
              (scripted_run / "events.jsonl").read_text().splitlines()]
    assert [e["tick"] for e in events if e["kind"] == "push"] == [70]
    assert [e["text"] for e in events if e["kind"] == "command"] == [
        "wave right hand", "raise both arms"]
    summary = json.loads((scripted_run / "summary.json").read_text())
    assert summary["active_after_s"] is not None
    assert summary["reaching"]["localization"] == "emulated"
    assert summary["reaching"]["root_error_rms_m"] > 0  # the filtered pose, not ground truth


def test_a_changed_script_is_reported_different_from_its_first_differing_tick(
        robot, models, scripted_run, tmp_path):
    """The recording's config edited (the second command 0.4 s earlier): the replay differs,
    exit code 1, and the first differing tick is where the arrays first differ."""
    edited = tmp_path / "edited"
    _rewrite(scripted_run, edited, config=lambda c: c.update(
        script=SCRIPT.replace("1.0:", "0.6:")))
    r = replay_run(edited, models=models, robot=robot)
    c = r["comparison"]
    assert r["exit_code"] == 1 and not c["bit_identical"] and "DIFFERENT" in r["verdict"]
    assert c["max_abs_diff"] > 1e-3 and not c["commands_at_recorded_ticks"]
    recorded = np.load(scripted_run / "ticks.npz")
    replayed = np.load(edited / "replay" / "ticks.npz")
    n = min(len(recorded["tick"]), len(replayed["tick"]))
    same = np.all(recorded["measured"][:n] == replayed["measured"][:n], axis=1) & np.all(
        recorded["command_q"][:n] == replayed["command_q"][:n], axis=1)
    first = int(recorded["tick"][np.flatnonzero(~same)[0]])
    assert c["first_diff_tick"] == first
    assert 30 <= first <= 50  # the command now applies at tick 30 (0.6 s), not 50


def test_a_truncated_recording_replays_its_recorded_part(robot, models, scripted_run,
                                                         tmp_path):
    cut = tmp_path / "cut"
    size = (scripted_run / "run.mcap").stat().st_size
    _rewrite(scripted_run, cut, keep_bytes=size * 2 // 3)
    recording = read_recording(cut / "run.mcap")
    assert not recording.complete and 0 < len(recording.ticks)
    r = replay_run(cut, models=models, robot=robot)
    c = r["comparison"]
    assert c["ticks_compared"] == len(recording.ticks) == c["ticks_recorded"]
    assert r["exit_code"] == 0 and c["bit_identical"]
    assert any("cut short" in n for n in r["notes"])


def test_live_commands_over_the_socket_are_reapplied_at_their_ticks(robot, models, tmp_path):
    """A text command and later a stop sent over the real TCP channel while a lockstep run
    goes: the recording says at which ticks they were applied, the replay (no socket)
    applies them there and reproduces the run bit for bit, stop included."""
    out = tmp_path / "live"
    cfg = RunConfig(hal="mujoco", lockstep=True, worker="thread", duration_s=6.0,
                    text="stand still", port=0, out_dir=str(out))
    answers: list[dict] = []
    with Runtime(cfg, models, robot=robot) as rt:
        port = rt.server.port

        def sender() -> None:
            for at_tick, message in ((40, {"text": "raise both arms"}), (70, {"stop": True})):
                while rt.loop.tick < at_tick and not rt.loop.done:
                    time.sleep(0.002)
                answers.append(send_command(message, port=port))

        t = threading.Thread(target=sender)
        t.start()
        rt.run()
        t.join(10)
    assert [a["ok"] for a in answers] == [True, True]
    recording = read_recording(out / "run.mcap")
    live = [(e["tick"], a) for e in recording.events if e["kind"] == "command"
            for a in e["applied"] if a["live"]]
    assert [a["text"] for _, a in live] == ["raise both arms", None]
    assert live[1][1]["stop"] and 40 < live[0][0] < live[1][0] < 300
    recorded = np.load(out / "ticks.npz")
    assert recorded["tick"][-1] < 290  # the stop, not the 6 s, ended the run

    r = replay_run(out, models=models, robot=robot)
    replayed = np.load(out / "replay" / "ticks.npz")
    assert np.array_equal(replayed["measured"], recorded["measured"])
    assert np.array_equal(replayed["command_q"], recorded["command_q"])
    assert r["exit_code"] == 0 and r["comparison"]["bit_identical"]
    assert [c["tick"] for c in r["inputs"]["commands_reapplied"]] == [k for k, _ in live]
    again = read_recording(out / "replay" / "run.mcap")
    assert [(e["tick"], a) for e in again.events if e["kind"] == "command"
            for a in e["applied"] if a["live"]] == live  # replayable again, the same way


def test_the_cli_replays_a_bundle_run_and_refuses_a_changed_bundle(robot, tmp_path, capsys):
    """``rbfm-sdk run`` with a real (tiny) bundle on MuJoCo, ``rbfm-sdk replay`` of it: exit
    0, bit-identical; the bundle moved (--bundle) still replays; a file of it changed, or
    gone, is refused (exit 2) with the file named; so are an unknown config field and a
    directory without run.mcap."""
    from tests.test_export import make_tiny_bundle

    bundle = tmp_path / "bundle"
    make_tiny_bundle(robot, bundle)
    run = tmp_path / "run"
    rc = main(["run", "--bundle", str(bundle), "--worker", "thread", "--no-listen",
               "--hal", "mujoco", "--lockstep", "--duration", "0.8", "--out", str(run)])
    falls = json.loads((run / "summary.json").read_text())["falls"]
    assert rc == (1 if falls else 0)  # the untrained tiny models may fall: rc 1 then
    capsys.readouterr()
    assert main(["replay", str(run)]) == 0
    out = capsys.readouterr().out
    assert "bit-identical" in out and "first differing tick -" in out
    r = json.loads((run / "replay" / REPLAY_JSON).read_text())
    assert r["comparison"]["bit_identical"] and r["bundle"]["files_checked"] == [
        "planner.pt", "tracker.pt"]
    assert np.array_equal(np.load(run / "replay" / "ticks.npz")["measured"],
                          np.load(run / "ticks.npz")["measured"])

    moved = tmp_path / "moved"
    shutil.copytree(bundle, moved)
    shutil.rmtree(bundle)
    assert main(["replay", str(run), "--out", str(tmp_path / "r2")]) == 2
    assert "manifest.json missing" in capsys.readouterr().err
    with open(moved / "tracker.pt", "ab") as f:
        f.write(b"\0")
    assert main(["replay", str(run), "--bundle", str(moved)]) == 2
    err = capsys.readouterr().err
    assert "changed since the run" in err and "tracker.pt" in err and "planner.pt" not in err
    (moved / "planner.pt").unlink()
    assert main(["replay", str(run), "--bundle", str(moved)]) == 2
    assert "missing: planner.pt" in capsys.readouterr().err

    future = tmp_path / "future"
    _rewrite(run, future, config=lambda c: c.update(warp_drive=True))
    with pytest.raises(ConfigError, match="unknown key.*warp_drive"):
        replay_run(future)
    assert main(["replay", str(tmp_path)]) == 2
    assert "no such recording" in capsys.readouterr().err


def test_replay_help_states_the_exit_status(capsys):
    with pytest.raises(SystemExit):
        main(["replay", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "exit status: 0 when the replay of a lockstep run is bit-identical" in text
    assert "1 when it differs" in text and "sensitivity to timing" in text
