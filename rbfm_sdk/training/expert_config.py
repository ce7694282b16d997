"""The expert corpus's configuration: clip counts, durations, the controllers' radii and the
domain randomisation (per clip); written whole into the corpus card."""

from __future__ import annotations

from dataclasses import dataclass

from rbfm_sdk.falls import FALLING_HEIGHT_M


@dataclass(frozen=True, kw_only=True)
class ExpertCorpusConfig:
    """Clip counts, durations and the domain randomisation (per clip)."""

    policy: str = "holosoma-loco"
    seed: int = 0
    hold_s: tuple[float, float] = (3.0, 8.0)  # the commanded motion
    stand_s: tuple[float, float] = (1.0, 2.0)  # before, and (+1 s) after
    target_fraction: float = 0.3  # of the clips: walk to a target
    change_fraction: float = 0.15  # of the plain programs: a second speed halfway
    push_fraction: float = 0.3
    push_force_n: tuple[float, float] = (40.0, 100.0)
    friction_range: tuple[float, float] = (0.6, 1.2)
    mass_scale_range: tuple[float, float] = (0.9, 1.1)
    latency_s: tuple[float, float] = (0.0, 0.01)
    stop_radius_m: float = 0.45
    reach_fraction: float = 0.7  # of the target clips: stop at arm's length and reach
    reach_stop_radius_m: float = 0.34
    reach_tolerance_m: float = 0.06
    moving_fraction: float = 0.0  # of the target clips: follow a moving target, reach it
    follow_standoff_m: float = 0.36  # pelvis to target (xy) while following
    follow_tolerance_m: float = 0.1  # a kept clip's mean palm error while it follows
    follow_lead_s: float = 0.0  # a moving target's label: led this far (replan.lead_point)
    fall_height_m: float = FALLING_HEIGHT_M  # a clip whose pelvis drops here: discarded
