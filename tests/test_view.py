"""The browser view (:mod:`rbfm_sdk.view`): a real viser server on a free loopback port fed by
a real lockstep MuJoCo run through the public runtime, the same page playing back that run's
``run.mcap`` (whole and cut short), a real headless Chromium drawing it, and the CLI's
refusals (a port in use or out of range before the robot starts, no run.mcap, no viser)."""

from __future__ import annotations

import io
import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rbfm_sdk.cli import main
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.runtime.recording import read_recording
from rbfm_sdk.runtime.runner import RunConfig, Runtime
from rbfm_sdk.view.app import INSTALL_HINT, LiveView, Playback, ViewPage, check_port
from rbfm_sdk.view.scene import ROBOT_COLOR
from tests.fixtures.models import write_fixture_models
from tests.fixtures.runs import rewrite_recording


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("view_models"), robot)


@pytest.fixture(scope="module")
def live(robot, models, tmp_path_factory):
    """A 2 s lockstep MuJoCo run ("wave right hand", the fixture models) with the view
    attached; the page stays up for the tests below."""
    out = tmp_path_factory.mktemp("view") / "run"
    page = ViewPage(robot, 0)
    cfg = RunConfig(hal="mujoco", lockstep=True, worker="thread", duration_s=2.0,
                    text="wave right hand", out_dir=str(out))
    with Runtime(cfg, models, robot=robot) as rt:
        view = LiveView(page)
        view.attach(rt)
        summary = rt.run()
        deadline = time.monotonic() + 10.0  # let the view catch up with the last row
        while view.stats.ticks_seen < summary["ticks"] - 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(3 * view.plot_period_s)
        stats = view.close()
        listeners = list(rt.recorder.listeners)
        last = rt.recorder.arrays()["measured"][-1].copy()
    yield {"page": page, "stats": stats, "summary": summary, "out": out, "last": last,
           "listeners": listeners}
    page.close()


def _robot_pixels(png: bytes) -> int:
    """Pixels of the robot's hue (ROBOT_COLOR, shaded) in the middle of the 3D view (the
    panel on the right left out); the white page, the grey grid and the orange ghost count
    none."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int32)
    h, w, _ = img.shape
    mid = img[h // 8: 7 * h // 8, w // 8: 5 * w // 8]
    r, g, b = mid[..., 0], mid[..., 1], mid[..., 2]
    blue = (b - r > 50) & (b - g > 20)
    assert ROBOT_COLOR[2] - ROBOT_COLOR[0] > 50  # the hue the robot is drawn in
    return int(blue.sum())


def _cut_short(src: Path, dst: Path) -> None:
    """``src`` rewritten by mcap's writer in small chunks, then cut at 2/3 of its bytes (a
    crash mid-run): a fast lockstep run may fit in one chunk, which a cut would lose whole."""
    tmp = dst.with_suffix(".whole")
    rewrite_recording(src, tmp, chunk_size=4096)
    raw = tmp.read_bytes()
    dst.write_bytes(raw[: 2 * len(raw) // 3])


# --------------------------------------------------------------------------- live


def test_the_live_view_receives_every_tick_the_plan_and_draws_the_newest_state(live, robot):
    s, summary = live["stats"], live["summary"]
    assert summary["ticks"] >= 90 and summary["replans"] > 0
    # how many frames a lockstep run leaves time to draw depends on the machine's speed;
    # that the newest state is drawn (below) and every tick is seen does not
    assert 1 <= s.frames_drawn <= summary["ticks"] and s.ticks_seen >= summary["ticks"] - 1
    assert s.chunks_drawn > 0  # the ghost had a plan to show
    assert s.events_seen > 0 and s.events_dropped == 0
    assert live["listeners"] == []  # closed: no longer on the recorder's path
    page = live["page"]
    # the scene holds the run's last measured state, posed by mj_kinematics
    want = page.geometry.pose(live["last"])
    shift = np.r_[page.offset, 0.0]  # drawn shifted by the pelvis' xy in whole metres
    assert np.array_equal(page.offset, np.round(live["last"][:2]))
    for kind, handle in page.measured.handles.items():
        np.testing.assert_allclose(handle.batched_positions + shift, want[kind][0], atol=1e-5)
        np.testing.assert_allclose(np.abs(np.sum(handle.batched_wxyzs * want[kind][1], 1)),
                                   1.0, atol=1e-5)  # q and -q are one rotation
    # the plots carry the run's timing: the last WINDOW_S of lateness and tick compute
    t, late_ms, compute_ms = page.timing_plot.data
    assert len(t) >= summary["ticks"] - 2 and np.all(np.diff(t) > 0)
    a = np.load(live["out"] / "ticks.npz")
    np.testing.assert_allclose(compute_ms[-10:], 1e3 * a["compute_s"][-10:])
    assert len(page.planner_plot.data[0]) > 0


def test_in_real_time_the_view_draws_in_the_loops_idle_time(robot, models):
    """A real-time run (mock HAL, 1.5 s): the view draws from the idle gaps between ticks
    (the scene at <= 20 Hz, so fewer frames than ticks: at most 31 in 1.5 s plus the tail)
    and reads every row for its plots. How many gaps a busy machine leaves is not asserted."""
    page = ViewPage(robot, 0)
    try:
        cfg = RunConfig(hal="mock", lockstep=False, worker="thread", duration_s=1.5,
                        text="wave right hand")
        with Runtime(cfg, models, robot=robot) as rt:
            view = LiveView(page)
            view.attach(rt)
            summary = rt.run()
            time.sleep(1.0)
            stats = view.close()
        assert 1 <= stats.frames_drawn <= 20 * (1.5 + 1.0) + 1 < summary["ticks"]
        assert stats.ticks_seen >= summary["ticks"] - 1
    finally:
        page.close()


def test_the_page_draws_the_robot_in_a_headless_browser(live, tmp_path):
    """Real Chromium (software WebGL) on the live page after the run: the robot's pixels are
    there; a page whose robot is hidden has none (the check can fail)."""
    from rbfm_sdk.view.screenshot import screenshot

    page = live["page"]
    shot = screenshot(page.url, tmp_path / "live.png", ready=lambda p: _robot_pixels(p) > 3000)
    n = _robot_pixels(shot.read_bytes())
    assert n > 3000, f"{n} robot pixels in {shot}"


# --------------------------------------------------------------------------- playback


def test_playback_shows_the_recorded_ticks_and_opens_a_truncated_recording(live, robot,
                                                                           tmp_path):
    run_mcap = live["out"] / "run.mcap"
    rec = read_recording(run_mcap)
    page = ViewPage(robot, 0, option="--port")
    try:
        pb = Playback(page, rec).start(play=False)
        assert pb.state == "complete" and len(pb.tick) == live["summary"]["ticks"]
        pb.show(1.0)
        k = pb.index
        assert abs(pb.t_s[k] - 1.0) < 1e-9 and abs(pb.slider.value - 1.0) < 1e-9
        want = page.geometry.pose(pb.measured[k])["cylinder"][0]
        np.testing.assert_allclose(page.measured.handles["cylinder"].batched_positions
                                   + np.r_[page.offset, 0.0], want, atol=1e-5)
        assert "**recording** (complete)" in page.status.content
        pb.playing = True  # plays on from 1 s at speed 1
        time.sleep(0.5)
        assert pb.index > k
        pb.close()
        cut = tmp_path / "cut.mcap"
        _cut_short(run_mcap, cut)
        short = Playback(page, read_recording(cut)).start(play=False)
        assert short.state.startswith("cut short") and 0 < len(short.tick) < len(pb.tick)
        short.show(1e9)  # the last tick kept
        assert short.index == len(short.tick) - 1
        short.close()
    finally:
        page.close()


def test_the_view_command_serves_a_recording_and_refuses_a_directory_without_one(
        live, tmp_path, capsys):
    assert main(["view", str(live["out"]), "--port", "0", "--for", "0.5"]) == 0
    assert "ticks" in capsys.readouterr().err
    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "run.mcap" in err and "no such recording" in err


# --------------------------------------------------------------------------- refusals


def test_a_port_in_use_or_out_of_range_is_refused_before_the_robot_starts(tmp_path, capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(ConfigError, match=f"--view {port}: port {port} .* not free"):
            check_port(port)
        out = tmp_path / "run"
        rc = main(["run", "--hal", "mock", "--lockstep", "--duration", "1", "--no-listen",
                   "--out", str(out), "--view", str(port)])
        assert rc == 2 and f"port {port}" in capsys.readouterr().err
        assert not out.exists()  # nothing ran: no run directory
    for bad in (65536, -1):
        rc = main(["run", "--hal", "mock", "--lockstep", "--duration", "1", "--no-listen",
                   "--out", str(out), "--view", str(bad)])
        err = capsys.readouterr().err  # one line naming the flag, the value and the range
        assert rc == 2 and "--view" in err and str(bad) in err and "65535" in err, err
        assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_without_viser_the_view_says_how_to_install_it(robot, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "viser", None)  # import viser raises ImportError
    with pytest.raises(ConfigError, match="pip install"):
        ViewPage(robot, 0)
    rc = main(["run", "--hal", "mock", "--lockstep", "--duration", "1", "--no-listen",
               "--out", str(tmp_path / "run"), "--view", "0"])
    assert rc == 2 and INSTALL_HINT in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    assert INSTALL_HINT == 'pip install "rbfm-sdk[view]"'


def test_the_screenshot_check_finds_no_robot_on_a_blank_page():
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (1280, 800), (255, 255, 255)).save(buf, format="PNG")
    assert _robot_pixels(buf.getvalue()) == 0
