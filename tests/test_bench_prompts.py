"""The held-out prompt set the SDK ships (``rbfm_sdk/bench/prompts.yaml``): texts, timed
scripts, static and moving targets, none of them a text the planners are trained on; how
each kind becomes an episode."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.bench.job import BenchJob
from rbfm_sdk.bench.records import record_key
from rbfm_sdk.bench.suite import (
    PROMPTS,
    Case,
    cases,
    load_prompts,
    open_loop_reference,
    prompt_texts,
    run_config,
)
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization.targets import Static, parse_target_spec


def _norm(text: str) -> str:
    return " ".join(text.lower().split())


def training_texts(robot, monkeypatch) -> set[str]:
    """Every text the training corpora can attach to a motion: each ``_texts`` call of the
    synthetic corpus's plan functions seen whole (all base x adverb combinations, not only
    the drawn ones), over seeds that reach every speed and depth wording; the expert
    corpus's text constants and speed wordings; and the demo bundle's text table (what the
    shipped planner was trained on)."""
    from rbfm_sdk.bundle import load_text_table, read_manifest
    from rbfm_sdk.runtime.runner import DEMO_BUNDLE
    from rbfm_sdk.training import actions, expert_corpus

    seen: set[str] = set()
    real = actions._texts

    def spy(bases, adverbs, rng, k=4):
        seen.update(f"{b} {a}".strip() for b in bases for a in adverbs)
        return real(bases, adverbs, rng, k)

    monkeypatch.setattr(actions, "_texts", spy)
    monkeypatch.setattr(expert_corpus, "_texts", spy)
    for seed in range(12):
        rng = np.random.default_rng(seed)
        for fn in actions.library(rng).values():
            fn(robot.default_q, 60, rng)
    for side in (0, 1):
        for approach in (False, True):
            actions.reach_texts(side, approach, np.random.default_rng(0))
    words = {w for v in (0.0, 0.5, 9.0) for w in actions._speed_words(v, 0.3, 0.6)}
    for bases in actions.LOCOMOTION_TEXTS.values():
        seen.update(f"{b} {w}".strip() for b in bases for w in words | {""})
    for name in dir(expert_corpus):
        value = getattr(expert_corpus, name)
        if name.endswith("_TEXTS") and isinstance(value, tuple):
            seen.update(value)
    expert_corpus.stop_texts(0, 0)
    seen.update(load_text_table(read_manifest(DEMO_BUNDLE, robot)))
    return {_norm(t) for t in seen}


def test_no_prompt_is_a_training_text(robot, monkeypatch):
    trained = training_texts(robot, monkeypatch)
    # the gathering works: it has texts of every corpus, the drawn and the undrawn
    for t in ("walk forward", "wave right hand", "stop", "walk over to the goal",
              "squat down deeply", "go and reach the target carefully", "recover balance",
              "walk in a circle to the right briskly"):
        assert t in trained, t
    assert len(trained) > 350
    sent = [t for p in load_prompts() for t in prompt_texts(p)]
    assert len(sent) >= 20
    assert [t for t in sent if _norm(t) in trained] == []


def test_the_set_has_every_kind_in_turn_and_static_and_moving_targets():
    prompts = load_prompts()
    assert [p.kind for p in prompts[:6]] == ["text", "script", "target"] * 2
    assert {p.kind for p in prompts} == {"text", "script", "target"}
    targets = [parse_target_spec(p.target) for p in prompts if p.kind == "target"]
    assert any(isinstance(t, Static) for t in targets)
    moving = [t for t in targets if not isinstance(t, Static)]
    assert moving and all(not np.allclose(t.position_at(0.0), t.position_at(3.0))
                          for t in moving)
    assert all(p.text for p in prompts if p.kind == "target")  # a target goes with a text
    assert PROMPTS.is_file() and PROMPTS.parent.name == "bench"
    n = len(prompts)
    cs = cases(n + 2, 5, pushes=False, duration_s=3.0)
    assert [(c.kind, c.text, c.script, c.target) for c in cs[n:]] == \
        [(c.kind, c.text, c.script, c.target) for c in cs[:2]]  # the set cycles


def test_each_kind_becomes_its_run_config():
    by_kind = {}
    for c in cases(3, 1, pushes=False, duration_s=3.0):
        by_kind[c.kind] = (c, run_config("closed", c, 3.0, None))
    c, cfg = by_kind["text"]
    assert cfg.text == c.text and cfg.script is None and cfg.reaching is None
    c, cfg = by_kind["script"]
    assert cfg.script == c.script and cfg.text is None and cfg.reaching is None
    c, cfg = by_kind["target"]
    assert cfg.text == c.text and cfg.reaching is not None
    assert cfg.reaching.target == c.target and cfg.reaching.localization == "off"
    assert run_config("open", c, 3.0, "ref.npz").reaching is None  # open: the reference only
    assert run_config("latest", c, 3.0, None).reaching == cfg.reaching


def test_the_resume_key_holds_the_prompt(tmp_path):
    job = BenchJob(out=str(tmp_path), episodes=2, seed=0, pushes=False, duration_s=3.0,
                   bundle="b", engine="torchscript", exact=True)
    c = job.cases()[1]
    key = record_key(job, "closed", c)
    assert (key["kind"], key["script"], key["text"], key["target"]) == \
        ("script", c.script, None, None)
    other = Case(**{**c.__dict__, "script": c.script.replace("4:", "5:")})
    assert record_key(job, "closed", other) != key


@pytest.mark.parametrize("body, words", [
    ("texts: ['']", ["texts[0]", "non-empty"]),
    ("scripts: ['0:walk;3:cmd_vel=0.5,0,0']", ["scripts[0]", "no cmd_vel"]),
    ("scripts: ['walk']", ["SECONDS:text"]),
    ("targets: [{target: 'circle:radius=-1', text: go}]", ["radius=-1", "> 0"]),
    ("targets: [{target: 'static:x=1'}]", ["targets[0]", "{target: SPEC, text: TEXT}"]),
    ("moves: [a]", ["expected a mapping of texts, scripts, targets"]),
])
def test_a_bad_prompt_set_is_refused_naming_the_entry(tmp_path, body, words):
    path = tmp_path / "prompts.yaml"
    path.write_text(body + "\n")
    with pytest.raises(ConfigError) as err:
        load_prompts(path)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


class _Spy:
    """Records the text embedding and target of each chunk it plans; holds the prefix."""

    prefix_len, chunk_len, text_dim = 20, 40, 3

    def __init__(self) -> None:
        self.calls: list[tuple[object, object]] = []

    def plan(self, prefix_h, text_emb, target_h, seed=0):
        self.calls.append((None if text_emb is None else tuple(text_emb),
                           None if target_h is None else np.array(target_h)))
        return np.tile(prefix_h[-1], (self.chunk_len, 1))


class _Encoder:
    def encode(self, text):
        return np.array([len(text), text.count("a"), 1.0], dtype=np.float32)


def test_the_open_loop_rollout_follows_the_script_and_the_target_path(robot):
    """Chunk i starts at 0.8 i s: a script's text in force then, a target where it is then."""
    spy = _Spy()
    case = Case(index=0, text=None, seed=0, push=None, kind="script",
                script="0:stroll forward;1.0:crouch down low")
    frames = open_loop_reference(spy, _Encoder(), robot, case, 3.0)
    assert frames.shape == (160, 36)
    e = _Encoder()
    assert [c[0] for c in spy.calls] == [tuple(e.encode("stroll forward"))] * 2 + \
        [tuple(e.encode("crouch down low"))] * 2  # chunks at 0, 0.8 | 1.6, 2.4 s
    spy = _Spy()
    case = Case(index=0, text="chase it", seed=0, push=None, kind="target",
                target="circle:radius=1,period=20")
    open_loop_reference(spy, _Encoder(), robot, case, 2.0)
    path = parse_target_spec(case.target)
    assert len(spy.calls) == 3
    for i, (_, target_h) in enumerate(spy.calls):
        # the heading frame of the standing pose is the robot world here (yaw 0, x = y = 0)
        want = path.position_at(0.8 * i) - np.array([*robot.initial_root_pos_m[:2], 0.0])
        np.testing.assert_allclose(target_h, want, atol=1e-9)


def test_the_episodes_texts_are_encoded_once_for_every_worker():
    """``encode_texts``: every text the episodes command (their texts and their scripts'),
    encoded with the bundle's encoder; a worker's models given them (``BundleModels.texts``)
    answer each from the table, with no model loaded and no encoder process started."""
    from dataclasses import replace

    from rbfm_sdk.commands.bench import encode_texts
    from rbfm_sdk.runtime.commands import parse_script
    from rbfm_sdk.runtime.runner import resolve_bundle

    todo = cases(12, 0, pushes=False, duration_s=3.0)
    wanted = {c.text for c in todo if c.text} | {
        cmd.text for c in todo if c.script for _, cmd in parse_script(c.script) if cmd.text}
    models = resolve_bundle(None, engine="onnx")
    texts = encode_texts(models, todo)
    assert set(texts) == wanted and len(wanted) >= 3
    worker = replace(resolve_bundle(None, engine="onnx", preload_text=False),
                     texts={t: np.asarray(e, dtype=np.float32) for t, e in texts.items()})
    _, encoder = worker.load_planner()
    for t, e in texts.items():
        np.testing.assert_array_equal(encoder.encode(t), np.asarray(e, dtype=np.float32))
    assert encoder.misses == 0 and encoder.load_s is None and encoder._server is None
