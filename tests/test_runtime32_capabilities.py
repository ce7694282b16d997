"""Declared capabilities: a backend says what it can beyond the HAL contract through the
base's declarations (``pid``, ``prepare``) and the Protocols of :mod:`rbfm_sdk.hal.base`
(``Pushable``, ``Renderable``, ``Paced``), a tracker by naming the capability Protocols of
:mod:`rbfm_sdk.interfaces` among its bases; the runtime asks these, and refuses a
capability that is not there with a one-line error naming the flag."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal import create_backend
from rbfm_sdk.hal.base import Paced, Pushable, Renderable
from rbfm_sdk.interfaces import ArmSharing, GoalPreparing, StageLapping, TargetAware
from rbfm_sdk.runtime.profile import attach_tracker
from rbfm_sdk.runtime.video import VideoRecorder


def test_the_mock_declares_no_push_no_render_no_process(robot, tmp_path):
    mock = create_backend("mock", robot)
    assert mock.pid is None
    mock.prepare()  # nothing to start ahead: a no-op
    for cap in (Pushable, Renderable, Paced):
        assert not isinstance(mock, cap), cap.__name__
    with pytest.raises(ConfigError, match="--video: backend 'mock' cannot render"):
        VideoRecorder(mock, str(tmp_path / "v.mp4"))
    assert not (tmp_path / "v.mp4").exists()


def test_the_emulator_declares_push_render_and_pacing(robot):
    with create_backend("mujoco", robot, lockstep=True) as sim:
        assert all(isinstance(sim, cap) for cap in (Pushable, Renderable, Paced))
        frame = sim.render_frame(64, 48)
        sim.push("torso_link", [50.0, 0.0, 0.0], 0.05)
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8


def test_the_gait_blend_and_the_bundle_tracker_declare_what_they_provide():
    from rbfm_sdk.models.adapters import ModelTracker
    from rbfm_sdk.policies.blend import GaitBlendTracker
    from rbfm_sdk.policies.reference_tracker import SpecTracker

    for cls, has in ((GaitBlendTracker, (GoalPreparing, TargetAware, ArmSharing, StageLapping)),
                     (ModelTracker, (GoalPreparing, StageLapping)),
                     (SpecTracker, (StageLapping,))):
        for cap in (GoalPreparing, TargetAware, ArmSharing, StageLapping):
            assert issubclass(cls, cap) == (cap in has), (cls.__name__, cap.__name__)


def test_a_tracker_without_set_laps_is_not_handed_the_profiler():
    class Plain:
        goal_offsets = (0,)

    class Lapping(StageLapping):
        def __init__(self) -> None:
            self.laps: object = "unset"

        def set_laps(self, laps: object) -> None:
            self.laps = laps

    lapping = Lapping()
    assert not attach_tracker(Plain(), object())
    assert attach_tracker(lapping, "laps") and lapping.laps == "laps"
    assert attach_tracker(lapping, None) and lapping.laps is None
