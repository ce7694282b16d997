"""Bounded seams (issue 29 item 2): the jerk-limited transition keeps its bounds and lands
on the new chunk; the chunk buffer uses it only where the ensemble could not absorb a seam;
and the demo bundle's once-faulting switches now end with no fault and no fall."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.motion import FRAME_DIM, JOINTS, ROOT_QUAT
from rbfm_sdk.runtime.chunks import ChunkBuffer, EnsembleConfig
from rbfm_sdk.runtime.transitions import SeamLimiter, TransitionConfig

DT = 0.02
N = 29
CFG = TransitionConfig()
TOL = 1e-6


def _smooth_chunk(rng: np.random.Generator, start: np.ndarray, rows: int,
                  speed: float) -> np.ndarray:
    """A chunk ``(rows, N)`` starting at ``start``, each joint moving on a sine of at most
    ``speed`` rad/s."""
    t = np.arange(rows)[:, None] * DT
    amp = rng.uniform(0.0, 0.2, N)
    w = np.minimum(speed / np.maximum(amp, 1e-9), 2 * np.pi * rng.uniform(0.2, 1.0, N))
    return start + amp * np.sin(w * t + rng.uniform(0, 2 * np.pi, N))


def _bounds(dq0, chunk):
    """The bounds the limiter applies: the config's, the velocity's raised per joint to the
    start's and the chunk's own speed (never below the config's)."""
    speed = np.max(np.abs(np.gradient(chunk, DT, axis=0)), axis=0)
    vmax = np.maximum(CFG.max_vel_rad_s, 1.05 * np.maximum(np.abs(dq0), speed))
    return vmax, CFG.max_acc_rad_s2


@pytest.mark.parametrize("seed", range(40))
def test_transition_keeps_its_bounds_and_lands_on_the_chunk(seed):
    """Seeded random seams: start velocity within the bound, start acceleration anything
    (a 50 Hz reference's second difference: up to hundreds of rad/s²), a chunk up to
    2.5 rad away. The sampled transition never moves a joint faster than its velocity
    bound (plus what a start acceleration at the bound adds before the jerk bound brings it
    down) nor changes its velocity faster than its acceleration bound (finite differences
    of a jerk-limited trajectory are averages of its velocity / acceleration), starts from
    the given state, and where it lands within the chunk it equals the chunk there."""
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(-1.0, 1.0, N)
    dq0 = rng.uniform(-2.0, 2.0, N)
    ddq0 = rng.uniform(-300.0, 300.0, N)
    rows = int(rng.integers(20, 60))
    chunk = _smooth_chunk(rng, q0 + rng.uniform(-2.5, 2.5, N), rows, speed=2.0)
    lim = SeamLimiter(N, CFG, DT)
    out = np.zeros_like(chunk)
    m = lim.plan(q0, dq0, ddq0, chunk, out)
    assert 1 <= m <= rows
    vmax, amax = _bounds(dq0, chunk)
    vmax = vmax + amax**2 / (2 * CFG.max_jerk_rad_s3)  # a start at the acceleration bound
    path = np.vstack([q0, out[:m]])
    vel = np.diff(path, axis=0) / DT
    assert np.all(np.abs(vel) <= vmax + TOL), np.max(np.abs(vel) - vmax)
    acc = np.diff(path, n=2, axis=0) / DT**2
    assert np.all(np.abs(acc) <= amax + TOL), np.max(np.abs(acc) - amax)
    # starts from the given state: the first step is the start velocity, changed by at
    # most the acceleration bound over one tick
    assert np.all(np.abs(vel[0] - dq0) <= amax * DT + TOL)
    # never runs away: within the span of start and chunk, plus braking from dq0 (at
    # worst gently, its velocity falling over the whole transition)
    v = np.abs(dq0) + amax**2 / (2 * CFG.max_jerk_rad_s3)
    brake = v * (lim.last_duration_s / 2 + amax / CFG.max_jerk_rad_s3) + v**2 / (2 * amax) + 0.01
    assert np.all(out[:m] >= np.minimum(q0, chunk.min(0)) - brake)
    assert np.all(out[:m] <= np.maximum(q0, chunk.max(0)) + brake)
    if m < rows or lim.last_duration_s <= rows * DT + 1e-9:
        np.testing.assert_allclose(out[m - 1], chunk[m - 1], atol=1e-9)
        # and goes on with the chunk: no step into it faster than the bounds
        if m < rows:
            assert np.all(np.abs(chunk[m] - out[m - 1]) / DT <= vmax + TOL)


@pytest.mark.parametrize("seed", range(10))
def test_a_transition_longer_than_the_chunk_is_still_on_its_way(seed):
    """A seam too far for the chunk's 10 frames: every frame is the transition's, still
    within the bounds, and the last is nearer the chunk than the start was."""
    rng = np.random.default_rng(100 + seed)
    q0 = np.zeros(N)
    chunk = np.tile(rng.uniform(-2.5, 2.5, N), (10, 1))
    lim = SeamLimiter(N, CFG, DT)
    out = np.zeros_like(chunk)
    assert lim.plan(q0, np.zeros(N), np.zeros(N), chunk, out) == 10
    assert lim.last_duration_s > 10 * DT
    path = np.vstack([q0, out])
    assert np.all(np.abs(np.diff(path, axis=0)) <= CFG.max_vel_rad_s * DT + TOL)
    assert np.all(np.abs(out[-1] - chunk[-1]) <= np.abs(chunk[-1]) + TOL)
    assert np.abs(out[-1] - chunk[-1]).max() < np.abs(chunk[-1]).max()


def _frames(q: np.ndarray, rows: int) -> np.ndarray:
    f = np.zeros((rows, FRAME_DIM))
    f[:, 2] = 0.75
    f[:, ROOT_QUAT] = (1.0, 0.0, 0.0, 0.0)
    f[:, JOINTS] = q
    return f


def _run_buffer(config: EnsembleConfig, jump: np.ndarray, ticks: int = 120,
                switch: bool = True) -> tuple[np.ndarray, ChunkBuffer, int]:
    """A buffer fed a still chunk at 0, replanned every 30 ticks (a chunk of 40 from the
    tick after the replan, as the loop does), the replan at tick 30 ``jump`` away (with
    ``switch`` the first of a new command: another tag) and the later ones at the same
    place; returns the references taken, the buffer and the transition rows of the tick-30
    insert."""
    buf = ChunkBuffer(config)
    buf.insert(_frames(np.zeros(N), 40), 0, now_tick=0, tag=1)
    out = np.zeros((ticks, FRAME_DIM))
    replaced = 0
    for k in range(ticks):
        if k and k % 30 == 0:
            res = buf.insert(_frames(jump if k >= 30 else np.zeros(N), 40), k, now_tick=k,
                             tag=2 if switch else 1)
            replaced = res.transition if k == 30 else replaced
        assert buf.take(k, out[k])
    return out, buf, replaced


def test_buffer_bounds_a_seam_the_crossfade_cannot_absorb():
    """A 2.4 rad seam on the left shoulder (the wave -> raise switch's): blended as it
    comes, the reference moves it at 13 rad/s; bounded, at most 3 rad/s, and it reaches
    the new pose."""
    jump = np.zeros(N)
    jump[15] = -2.4
    free, _, _ = _run_buffer(EnsembleConfig(transition=None), jump)
    bounded, buf, replaced = _run_buffer(EnsembleConfig(), jump)
    v_free = np.abs(np.diff(free[:, JOINTS], axis=0)).max() / DT
    v_bounded = np.abs(np.diff(bounded[:, JOINTS], axis=0)).max() / DT
    assert v_free > 10.0
    assert v_bounded <= CFG.max_vel_rad_s + TOL
    assert replaced > 0 and buf.transitions >= 1
    np.testing.assert_allclose(bounded[-1, JOINTS], jump, atol=1e-9)
    acc = np.abs(np.diff(bounded[:, JOINTS], n=2, axis=0)).max() / DT**2
    assert acc <= CFG.max_acc_rad_s2 + TOL


def test_buffer_leaves_an_ordinary_seam_to_the_ensemble():
    """A 0.1 rad seam (the demo planner's ordinary replans disagree by < 0.1 rad): the
    references are exactly those of the buffer without bounded seams."""
    jump = np.zeros(N)
    jump[3] = 0.1
    free, _, _ = _run_buffer(EnsembleConfig(transition=None), jump)
    bounded, buf, replaced = _run_buffer(EnsembleConfig(), jump)
    np.testing.assert_array_equal(free, bounded)
    assert replaced == 0 and buf.transitions == 0


def test_a_command_change_is_bounded_from_a_smaller_seam():
    """0.35 rad (2 rad/s under the crossfade): a replan of the same command is left to the
    ensemble (the demo walk's own replans disagree by up to 0.39 rad), the first chunk of
    a new command is bounded (its switch bound, 1.5 rad/s, is exceeded)."""
    jump = np.zeros(N)
    jump[9] = 0.35
    free, _, _ = _run_buffer(EnsembleConfig(transition=None), jump, switch=False)
    same, _, same_rows = _run_buffer(EnsembleConfig(), jump, switch=False)
    np.testing.assert_array_equal(free, same)
    assert same_rows == 0
    switched, buf, rows = _run_buffer(EnsembleConfig(), jump, switch=True)
    assert rows > 0 and buf.transitions == 1
    assert np.abs(np.diff(switched[:, JOINTS], axis=0)).max() / DT <= CFG.max_vel_rad_s + TOL
    np.testing.assert_allclose(switched[-1, JOINTS], jump, atol=1e-9)


def test_transition_config_names_a_bad_bound():
    with pytest.raises(ConfigError, match=r"TransitionConfig.max_acc_rad_s2 = nan"):
        TransitionConfig(max_acc_rad_s2=float("nan"))
    with pytest.raises(ConfigError, match=r"TransitionConfig.max_vel_rad_s = 0"):
        TransitionConfig(max_vel_rad_s=0)
    with pytest.raises(ConfigError, match=r"EnsembleConfig.transition"):
        EnsembleConfig(transition=3.0)  # type: ignore[arg-type]


#: the switches that faulted on main (lockstep, switched at 6 s)
ONCE_FAULTING = (("wave right hand", "raise both arms"), ("raise both arms", "walk forward"),
                 ("raise both arms", "turn left"), ("raise both arms", "stand still"))


@pytest.mark.slow
def test_once_faulting_switches_end_without_fault_or_fall(robot):
    """The demo bundle, lockstep on the batched engine: each once-faulting switch at 6 s,
    3 s more, ends with no fault and no fall; the first of them with the ensemble's seams
    unbounded still faults (so the check can fail)."""
    from rbfm_sdk.bench.engine import BatchedEngine
    from rbfm_sdk.runtime.runner import RunConfig

    def config(a: str, b: str, ensemble: EnsembleConfig) -> RunConfig:
        return RunConfig(hal="mujoco", lockstep=True, duration_s=9.0,
                         script=f"0:{a};6:{b}", ensemble=ensemble)

    configs = [config(a, b, EnsembleConfig()) for a, b in ONCE_FAULTING]
    configs.append(config(*ONCE_FAULTING[0], EnsembleConfig(transition=None)))
    episodes = BatchedEngine(robot=robot).run(configs)
    for (a, b), ep in zip(ONCE_FAULTING, episodes, strict=False):
        faults = [e for e in ep.recorder.events if e.get("kind") == "fault"]
        assert not faults, f"{a} -> {b}: {faults}"
        assert ep.summary["falls"] == 0 and ep.summary["final_mode"] == "DAMPING"
        assert ep.summary["duration_s"] >= 8.9, f"{a} -> {b} ended early"
    unbounded = [e for e in episodes[-1].recorder.events if e.get("kind") == "fault"]
    assert unbounded, "wave -> raise with unbounded seams no longer faults: the check is void"
