"""The package installs under one top-level name and a built wheel carries the assets."""

import importlib
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym

ROOT = Path(__file__).resolve().parents[1]


def test_import_registers_environments_under_one_namespace():
    import spot_maniskill

    for sub in ("tasks", "planners", "assets", "learning", "execution"):
        mod = importlib.import_module(f"spot_maniskill.{sub}")
        assert mod.__name__.startswith("spot_maniskill.")
    for env_id in ("SpotBlockStacking-v1", "SpotConstrainedPacking-v1", "SpotTableBussing-v1"):
        assert env_id in gym.registry, env_id
    assert spot_maniskill.__version__


def test_wheel_contains_code_and_assets(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("spot_maniskill-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    # every package of the source tree, under its installed name: the task packages among them
    mapped = {
        "tasks": "spot_maniskill/tasks",
        "planners": "spot_maniskill/planners",
        "assets": "spot_maniskill/assets",
    }
    for init in ROOT.glob("**/__init__.py"):
        rel = init.relative_to(ROOT)
        if rel.parts[0] not in (*mapped, "spot_maniskill"):
            continue
        installed = "/".join([mapped.get(rel.parts[0], rel.parts[0]), *rel.parts[1:]])
        assert installed in names, f"{rel} is not in the wheel (pyproject.toml's packages?)"
        for module in init.parent.glob("*.py"):
            assert installed.replace("__init__.py", module.name) in names, module
    for task in ("block_stacking", "constrained_packing", "table_bussing"):
        assert f"spot_maniskill/tasks/{task}/__init__.py" in names
    assert not any(n.startswith(("tasks/", "planners/", "assets/")) for n in names)
    scenes = [n for n in names if n.startswith("spot_maniskill/assets/scenes/") and n.endswith(".json")]
    assert len(scenes) >= 40
    # installed from the wheel (not the source tree), the package finds its own scenes and checkpoints
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
    )
    probe = (
        "import spot_maniskill, spot_maniskill.suites as s, spot_maniskill.learning.loading as l\n"
        "print(spot_maniskill.__file__)\n"
        "print(sorted(p.name for p in l.default_checkpoint_dir().glob('*/*.pt'))[:1])\n"
        "print(len(list(s.SCENES_DIR.rglob('*.json'))))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "SPOT_CHECKPOINT_DIR"}
    out = subprocess.run(
        [sys.executable, "-c", probe],
        env={**env, "PYTHONPATH": str(target)},
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    where, ckpts, n_scenes = out.stdout.splitlines()
    assert where.startswith(str(target)) and ckpts != "[]" and int(n_scenes) >= 40
