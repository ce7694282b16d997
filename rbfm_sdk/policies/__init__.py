"""Expert policies: RL policies (ONNX) whose observation/action contract is data.

Below the runtime: a policy knows the HAL's value types (:class:`RobotState`), not its
backends, and runs through the same loop and safety supervisor as the planner + tracker pair
(:class:`PolicyTracker` for velocity policies and :class:`SpecTracker` for reference-driven
ones are both :class:`~rbfm_sdk.interfaces.Tracker`). Shipped specs live in ``specs/``;
``holosoma-loco`` is holosoma's G1 29-DoF walking policy, ``twist2`` TWIST2's general motion
tracker (its weights are the user's to download). See ``docs/policies.md`` for writing the
spec of your own policy.
"""

from rbfm_sdk.policies.onnx_policy import OnnxPolicy
from rbfm_sdk.policies.reference_tracker import SpecTracker
from rbfm_sdk.policies.spec import PolicySpec, available_specs, load_spec
from rbfm_sdk.policies.tracker import PolicyTracker
from rbfm_sdk.policies.velocity import integrate_twist, twist_from_frames

__all__ = ["OnnxPolicy", "PolicySpec", "PolicyTracker", "SpecTracker", "available_specs",
           "integrate_twist", "load_spec", "twist_from_frames"]
