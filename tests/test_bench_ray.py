"""``rbfm-sdk bench --ray``: the workers' shares as Ray tasks on a local Ray instance that the
bench starts itself (and shuts down), giving exactly the local run's episodes with
``--exact``, resuming like it, and refused with the extra's name where Ray is missing."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from rbfm_sdk.cli import main

RUN = ["--episodes", "3", "--systems", "closed", "--seed", "2", "--duration", "2",
       "--exact"]


@pytest.mark.usefixtures("one_torch_thread")
def test_a_resumed_ray_bench_on_two_workers_equals_the_local_run(tmp_path):
    import ray  # the dev extra installs it
    local = tmp_path / "local"
    assert main(["bench", *RUN, "--out", str(local)]) == 0
    first = json.loads((local / "results.json").read_text())
    out = tmp_path / "ray"
    shutil.copytree(local, out)
    for i in (1, 2):  # killed after episode 0: the other two go to two Ray tasks
        (out / "episodes" / "closed" / f"{i:03d}.json").unlink()
    kept = (out / "episodes" / "closed" / "000.json").read_text()
    assert not ray.is_initialized()
    assert main(["bench", *RUN, "--workers", "2", "--ray", "--out", str(out)]) == 0
    assert not ray.is_initialized()  # the bench's own local instance is shut down
    res = json.loads((out / "results.json").read_text())
    assert res["config"]["ray"] == "" and res["config"]["workers"] == 2
    assert res["systems"]["closed"]["ran"] == 2
    assert (out / "episodes" / "closed" / "000.json").read_text() == kept
    for i in (1, 2):  # the records the Ray tasks sent back, written by the driver
        assert (out / "episodes" / "closed" / f"{i:03d}.json").read_text() == \
            (local / "episodes" / "closed" / f"{i:03d}.json").read_text()
    got, want = res["systems"]["closed"], first["systems"]["closed"]
    assert got["episodes"] == want["episodes"] and got["aggregate"] == want["aggregate"]
    assert all(e["seams"] >= 1 for e in got["episodes"])


def test_without_ray_the_bench_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "bench"
    rc = main(["bench", *RUN, "--ray", "--out", str(out)])
    assert rc != 0
    assert 'pip install "rbfm-sdk[ray]"' in capsys.readouterr().err
    assert not out.exists()  # refused before any episode ran


def test_the_sdk_does_not_import_ray_unless_asked():
    code = ("import sys\n"
            "import rbfm_sdk.cli, rbfm_sdk.commands.bench, rbfm_sdk.bench.suite, "
            "rbfm_sdk.bench.plots, rbfm_sdk.bench.engine\n"
            "assert 'ray' not in sys.modules, 'ray imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
