"""``rbfm-sdk run --profile``: the per-stage breakdown of every tick and the start-up stages,
on the mock HAL with a real (tiny, exported) bundle whose tracker adds the inverse-dynamics
feed-forward, so every stage of the loop and of the tracker runs."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
import torch

from rbfm_sdk.cli import main
from rbfm_sdk.runtime.profile import STAGES, TickProfiler
from tests.fixtures.models import write_fixture_models
from tests.fixtures.runs import mock_run

TRACKER_STAGES = ("tracker_other", "observe", "infer", "feedforward")
# a lockstep mock run from the CLI: texts encoded from the table before the robot engages
# (text_encode), no live channel so no command_server stage nor encoder warm-up
STARTUP_STAGES = ("process", "runtime_init", "planner_start", "tracker_load", "hal_create",
                  "text_encode", "loop_build", "planner_wait", "hal_connect", "tracker_warmup",
                  "first_tick")


@pytest.fixture(scope="module")
def bundle(robot, tmp_path_factory):
    """A tiny exported bundle whose (untrained) tracker adds the inverse-dynamics
    feed-forward."""
    from rbfm_sdk.exporters.bundle_writer import export_bundle
    from rbfm_sdk.models.observation import ObsSpec
    from rbfm_sdk.models.tracker import TrackerConfig, build_tracker
    from tests.test_export import TINY_PLANNER, tiny_models

    out = tmp_path_factory.mktemp("profile") / "bundle"
    planner, _ = tiny_models(0)
    cfg = TrackerConfig(n_layers=1, d_model=16, n_heads=2,
                        obs=ObsSpec(feedforward="inverse_dynamics"))
    torch.manual_seed(0)
    export_bundle(planner=planner, planner_cfg=TINY_PLANNER, tracker=build_tracker(cfg),
                  tracker_cfg=cfg, robot=robot, out_dir=out)
    return str(out)


@pytest.fixture(scope="module")
def profiled(robot, bundle, tmp_path_factory):
    """A profiled 2 s run of the bundle: ``(summary, run directory)``. The mock serves one
    standing state over and over (its ``script``), so the untrained tracker stays ACTIVE
    (on the mock's ideal servo or in the emulator it falls within a second)."""
    from rbfm_sdk.hal.mock import MockBackend, MockOptions
    from rbfm_sdk.runtime.runner import BundleModels, RunConfig, Runtime

    with MockBackend(robot) as probe:
        standing = probe.read_state()
    out = tmp_path_factory.mktemp("profiled") / "run"
    config = RunConfig(hal="mock", worker="thread", duration_s=2.0, profile=True,
                       out_dir=str(out))
    with Runtime(config, BundleModels(path=bundle, preload_text=False),
                 backend=MockBackend(robot, MockOptions(script=[standing])), robot=robot) as rt:
        summary = rt.run()
    assert summary["faults"] == 0 and "HOLD->ACTIVE" in summary["transitions"]
    return summary, out


def test_every_stage_has_ordered_percentiles_and_a_share_of_the_period(profiled):
    s, _ = profiled
    p = s["profile"]
    assert p["ticks"] == s["ticks"] > 100 and p["period_ms"] == 20.0
    assert list(p["stages_ms"]) == list(STAGES)
    for name, st in [*p["stages_ms"].items(), ("tick", p["tick_ms"])]:
        assert st["ticks"] > 0, name  # every stage ran: the tracker splits its call
        assert 0 < st["p50"] <= st["p99"] <= st["max"], (name, st)
        assert st["p99_period_pct"] == pytest.approx(100 * st["p99"] / 20.0, abs=0.01)
    assert p["tick_ms"]["ticks"] == s["ticks"]
    # the tracker's stages run on the ticks it ran, the loop's own on every tick
    assert {p["stages_ms"][n]["ticks"] for n in TRACKER_STAGES} == {
        p["stages_ms"]["feedforward"]["ticks"]}
    assert all(p["stages_ms"][n]["ticks"] == s["ticks"] for n in ("read", "safety", "write"))


def test_the_stages_of_every_tick_add_up_to_its_total(profiled):
    s, out = profiled
    prof, ticks = np.load(out / "profile.npz"), np.load(out / "ticks.npz")
    stage_ns, total_ns = prof["stage_ns"], prof["total_ns"]
    assert list(prof["stages"]) == list(STAGES) and stage_ns.shape == (s["ticks"], len(STAGES))
    np.testing.assert_array_equal(prof["tick"], ticks["tick"])
    assert (total_ns > 0).all() and (stage_ns >= 0).all()
    assert (stage_ns.sum(axis=1) <= total_ns + 100_000).all()  # + 0.1 ms
    np.testing.assert_array_equal(stage_ns.sum(axis=1), total_ns)  # laps partition the tick
    # against the loop's own timers (time.perf_counter): its compute (tick start → request
    # posted) lies inside the profiled tick, the tracker call inside the tracker's stages,
    # and the network's stages inside the tracker call
    tol_ns = 1_000
    assert (1e9 * ticks["compute_s"] <= total_ns + tol_ns).all()
    cols = [STAGES.index(n) for n in TRACKER_STAGES]
    tracked = ticks["tracker_s"] > 0
    np.testing.assert_array_equal(stage_ns[:, STAGES.index("infer")] > 0, tracked)
    assert (1e9 * ticks["tracker_s"] <= stage_ns[:, cols].sum(axis=1) + tol_ns).all()
    assert (stage_ns[:, cols[1:]].sum(axis=1) <= 1e9 * ticks["tracker_s"] + tol_ns).all()


def test_the_cli_prints_the_profile_and_writes_the_startup_stages(bundle, tmp_path):
    out = tmp_path / "run"
    console = io.StringIO()
    with contextlib.redirect_stdout(console):
        main(["run", "--hal", "mock", "--lockstep", "--duration", "0.5", "--profile",
              "--bundle", bundle, "--worker", "thread", "--no-listen", "--out", str(out)])
    s = json.loads((out / "summary.json").read_text())
    st = s["startup_s"]
    assert list(st) == [*STARTUP_STAGES, "total"]
    assert all(v >= 0 for v in st.values())
    assert st["total"] == pytest.approx(sum(st[k] for k in STARTUP_STAGES), abs=0.01)
    assert st["tracker_load"] > 0 and st["process"] > 0  # the CLI counts from process start
    assert {"torch_import", "planner_load"} <= set(s["planner_startup_s"])
    assert s["active_after_s"] is not None and s["active_after_s"] >= 0
    assert list(s["profile"]["stages_ms"]) == list(STAGES) and (out / "profile.npz").is_file()
    text = console.getvalue()
    assert "tick profile" in text and "tick total" in text and "start-up (s)" in text
    for name in [*STAGES, *STARTUP_STAGES]:
        assert name in text, name


def test_an_unprofiled_run_has_startup_stages_and_no_profile(robot, tmp_path):
    models = write_fixture_models(tmp_path / "models", robot)
    out = tmp_path / "run"
    rt, s = mock_run(robot, models, duration_s=1.0, out_dir=str(out))
    assert rt.loop.profiler.enabled is False and "profile" not in s
    assert not (out / "profile.npz").exists()
    st = json.loads((out / "summary.json").read_text())["startup_s"]
    assert "process" not in st  # only the CLI counts from process start
    assert {"planner_start", "tracker_load", "planner_wait", "tracker_warmup",
            "first_tick"} <= set(st)


def test_a_profiled_run_of_a_tracker_that_does_not_split_its_call(robot, tmp_path):
    """The fixture tracker has no stages of its own: its call is tracker_other."""
    models = write_fixture_models(tmp_path / "models", robot)
    _, s = mock_run(robot, models, duration_s=1.0, profile=True)
    stages = s["profile"]["stages_ms"]
    assert stages["tracker_other"]["ticks"] > 0
    assert all(stages[n]["ticks"] == 0 and stages[n]["p50"] is None
               for n in ("observe", "infer", "feedforward"))


def test_an_unfinished_tick_is_dropped_and_rows_grow_past_the_capacity():
    p = TickProfiler(capacity=2)
    p.lap(1)  # before any tick (a warm-up): never reported
    for k in range(5):
        p.begin(k)
        p.lap(0)
        if k == 2:
            continue  # an exception inside the tick: it never ends
        p.end(1)
    a = p.arrays()
    assert p.n == 4 and list(a["tick"]) == [0, 1, 3, 4]
    np.testing.assert_array_equal(a["stage_ns"].sum(axis=1), a["total_ns"])
    assert (a["stage_ns"][:, 2:] == 0).all()
