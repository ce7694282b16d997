"""Layering: the runtime never needs the training code.

Each check runs in a fresh interpreter with ``rbfm_sdk.training`` blocked (a ``sys.meta_path``
finder that raises ImportError for it and everything under it), so a training import added
anywhere the runtime goes — at module level or lazily on the way through a run — fails here.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

BLOCK = """
import importlib.abc
import sys


class _BlockTraining(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "rbfm_sdk.training" or name.startswith("rbfm_sdk.training."):
            raise ImportError(f"layering: the runtime imported {name}")
        return None


sys.meta_path.insert(0, _BlockTraining())
"""

# every module of these packages is imported (their optional third-party extras aside)
RUNTIME_PACKAGES = ("rbfm_sdk.runtime", "rbfm_sdk.policies", "rbfm_sdk.localization",
                    "rbfm_sdk.hal")


def _run_blocked(body: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess:
    code = BLOCK + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout_s)


def _ok(proc: subprocess.CompletedProcess) -> None:
    assert proc.returncode == 0, f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr[-4000:]}"


def test_the_block_itself_refuses_training_imports():
    proc = _run_blocked("""
        try:
            import rbfm_sdk.training.ik  # noqa: F401
        except ImportError as exc:
            assert "layering" in str(exc), exc
            print("refused")
        else:
            raise SystemExit("rbfm_sdk.training.ik imported under the block")
    """)
    _ok(proc)
    assert "refused" in proc.stdout


def test_runtime_modules_import_without_training():
    proc = _run_blocked(f"""
        import importlib
        import pkgutil

        import rbfm_sdk.bundle
        import rbfm_sdk.commands.run
        import rbfm_sdk.kinematics
        import rbfm_sdk.policies
        import rbfm_sdk.runtime.runner

        skipped = []
        for pkg_name in {RUNTIME_PACKAGES!r}:
            pkg = importlib.import_module(pkg_name)
            for info in pkgutil.walk_packages(pkg.__path__, pkg_name + "."):
                try:
                    importlib.import_module(info.name)
                except ModuleNotFoundError as exc:  # an optional extra (unitree_sdk2py, ...)
                    if exc.name is None or exc.name.startswith("rbfm_sdk"):
                        raise
                    skipped.append((info.name, exc.name))
        print("skipped", skipped)
        assert not [m for m in sys.modules if m.startswith("rbfm_sdk.training")]
    """)
    _ok(proc)


def test_demo_bundle_tracker_and_a_reaching_run_without_training():
    """The demo bundle resolves and builds its tracker (BFM + gait blend); a Runtime runs a
    lockstep mock reach (its scoring takes the palms by forward kinematics: the mock has no
    emulator bodies) with the fixture models, all with the training package blocked."""
    proc = _run_blocked("""
        import tempfile
        from pathlib import Path

        from rbfm_sdk.config import load_robot_config
        from rbfm_sdk.hal.mock import MockBackend
        from rbfm_sdk.runtime.reaching import ReachingConfig
        from rbfm_sdk.runtime.runner import RunConfig, Runtime, resolve_bundle
        from tests.fixtures.models import write_fixture_models

        robot = load_robot_config()
        demo = resolve_bundle(None, preload_text=False, engine="torchscript")
        tracker = demo.load_tracker()
        print("tracker", type(tracker).__name__, len(tracker.goal_offsets))

        models = write_fixture_models(Path(tempfile.mkdtemp()), robot)
        reaching = ReachingConfig(target="static:x=0.5,y=0.2,z=1.0", localization="emulated")
        cfg = RunConfig(hal="mock", worker="thread", duration_s=1.0, reaching=reaching)
        with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
            summary = rt.run()
        assert "HOLD->ACTIVE" in summary["transitions"], summary["transitions"]
        assert summary["reaching"]["scored"], summary["reaching"]
        print("reached", summary["reaching"]["min_distance_m"])
        assert not [m for m in sys.modules if m.startswith("rbfm_sdk.training")]
    """)
    _ok(proc)
    assert "tracker GaitBlendTracker" in proc.stdout and "reached" in proc.stdout


def test_run_reference_loads_a_motion_without_training(tmp_path):
    import numpy as np

    frames = np.zeros((10, 36))
    frames[:, 2], frames[:, 3] = 0.78, 1.0
    np.savez(tmp_path / "m.npz", frames=frames)
    proc = _run_blocked(f"""
        from rbfm_sdk.runtime.reference import load_reference

        assert load_reference({str(tmp_path / "m.npz")!r}).shape == (10, 36)
    """)
    _ok(proc)


def test_an_onnx_bundle_loads_and_plans_without_torch():
    """Both sides of an ONNX bundle — the control loop's (tracker, gait blend with its RL
    expert, feed-forward) and the planner's (a plan for a text in the bundle's table) — never
    import torch: the import took 6.9 s of a 9.1 s tracker load on the loaded 2-core
    machine, on the path to the first tick."""
    code = """
    import sys

    import numpy as np

    from rbfm_sdk.runtime.runner import resolve_bundle

    models = resolve_bundle(None, engine="onnx", preload_text=False)
    tracker = models.load_tracker()
    assert type(tracker).__name__ == "GaitBlendTracker", type(tracker)
    planner, encoder = models.load_planner()
    chunk = planner.plan(np.zeros((20, 36)), encoder.encode("walk forward"), None, seed=0)
    assert chunk.shape == (40, 36), chunk.shape
    torch = sorted(m for m in sys.modules if m == "torch" or m.startswith("torch."))
    print("torch modules:", torch[:5])
    assert not torch
    """
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT,
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr


def test_the_fall_rule_imports_neither_the_runtime_nor_the_training():
    """``rbfm_sdk.falls`` is shared by the supervisor and the training code: it imports
    nothing of the SDK, so neither side drags the other in through it."""
    proc = _run_blocked("""
        import rbfm_sdk.falls

        others = sorted(m for m in sys.modules
                        if m.startswith("rbfm_sdk.") and m != "rbfm_sdk.falls")
        assert not others, others
    """)
    _ok(proc)


# ------------------------------------------------------------------------- import cycles

PACKAGE_ROOTS = {"rbfm_sdk": ROOT / "rbfm_sdk", "rbfm_sdk.hal": ROOT / "hal",
                 "rbfm_sdk.exporters": ROOT / "exporters",
                 "rbfm_sdk.firmware_configs": ROOT / "firmware_configs"}


def _module_graph() -> dict[str, set[str]]:
    """Every SDK module → the SDK modules it imports at module level (``TYPE_CHECKING``
    blocks and imports inside functions, the lazy ones, left out)."""
    import ast

    mods = {}
    for pkg, root in PACKAGE_ROOTS.items():
        for f in root.rglob("*.py"):
            parts = [p for p in f.relative_to(root).with_suffix("").parts if p != "__init__"]
            mods[".".join([pkg, *parts])] = f
    graph: dict[str, set[str]] = {}
    for name, f in mods.items():
        deps: set[str] = set()
        for node in ast.parse(f.read_text()).body:
            if (isinstance(node, ast.If) and isinstance(node.test, ast.Name)
                    and node.test.id == "TYPE_CHECKING"):
                continue
            if not isinstance(node, ast.Import | ast.ImportFrom | ast.Try | ast.If):
                continue
            for n in ast.walk(node):
                if isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                    deps.add(n.module)
                    deps.update(f"{n.module}.{a.name}" for a in n.names)
                elif isinstance(n, ast.Import):
                    deps.update(a.name for a in n.names)
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_module_level_import_cycle():
    graph = _module_graph()
    assert len(graph) > 150 and "rbfm_sdk.runtime.loop" in graph["rbfm_sdk.runtime.runner"]
    assert _cycles(graph) == []
    # the check can fail: a cycle added to a copy of the graph is found
    graph["rbfm_sdk.hashing"] = graph["rbfm_sdk.hashing"] | {"rbfm_sdk.bundle"}
    assert any("rbfm_sdk.hashing" in c for c in _cycles(graph))


def test_policies_never_import_the_bundle_and_the_bundle_reader_never_the_writers():
    _ok(_run_blocked("""
        import sys
        import rbfm_sdk.policies.blend, rbfm_sdk.policies.onnx_policy
        import rbfm_sdk.policies.reference_tracker, rbfm_sdk.policies.spec
        assert "rbfm_sdk.bundle" not in sys.modules, "the policies imported the bundle"
        from rbfm_sdk.bundle import load_bundle
        from rbfm_sdk.config import load_robot_config
        from rbfm_sdk.runtime.models_source import DEMO_BUNDLE
        load_bundle(DEMO_BUNDLE, load_robot_config("g1_29dof"), warmup=False)
        writers = [m for m in sys.modules if m.startswith("rbfm_sdk.exporters.bundle_writer")]
        assert not writers, f"reading a bundle imported {writers}"
    """))
