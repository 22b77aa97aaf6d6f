"""Scene suites: folders of scene JSON files drawn by an env's sampler from fixed seeds.

    python -m spot_maniskill.suites --env SpotBlockStacking --out assets/scenes/block_stacking/len2 \
        --n 10 --seed 1000 --kwarg sampler=plan_length --kwarg plan_length=2

Shipped suites live under `spot_maniskill/assets/scenes/<task>/...`; `load_suite` reads one back.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import spot_maniskill.assets
from spot_maniskill.envs import make_env
from spot_maniskill.scene import Scene

SCENES_DIR = Path(spot_maniskill.assets.__file__).parent / "scenes"


def write_suite(env_id: str, out_dir: str | Path, n: int, seed: int, **env_kwargs) -> list[Path]:
    """Reset the env with seeds ``seed .. seed+n-1`` and save each episode's scene as NNN.json."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = make_env(env_id, obs_mode="state", render_backend="none", **env_kwargs)
    paths = []
    try:
        for i in range(n):
            env.reset(seed=seed + i)
            scene = env.unwrapped.episode_scene()
            scene = Scene(scene.env_id, scene.objects, scene.goal, {**scene.meta, "seed": seed + i})
            paths.append(scene.save(out_dir / f"{i:03d}.json"))
    finally:
        env.close()
    return paths


def load_suite(folder: str | Path) -> list[Scene]:
    """All scenes of a suite folder (absolute, or relative to the shipped scenes), in file order."""
    folder = suite_path(folder)
    files = sorted(folder.glob("*.json"))
    if not files:
        raise FileNotFoundError(f"no scene files in {folder}")
    return [Scene.load(f) for f in files]


def suite_path(suite: str | Path) -> Path:
    """``suite`` as given where it exists, else under the shipped scenes."""
    return Path(suite) if Path(suite).exists() else SCENES_DIR / suite


def suite_files(suites: list[str], max_per_folder: int = 0) -> list[Path]:
    """The scene files of ``suites``: each a scene file, a folder of them or a folder of such folders
    (searched recursively), as a path or relative to the shipped scenes; at most ``max_per_folder`` from each
    folder that holds scene files (0: all), in path order. `FileNotFoundError` naming a suite that does not
    exist or holds no scene file."""
    files = []
    for suite in suites:
        root = suite_path(suite)
        if not root.exists():
            raise FileNotFoundError(
                f"suite {suite!r}: no such scene file or folder (here or under {SCENES_DIR})"
            )
        if root.is_file():
            files.append(root)
            continue
        found = sorted(root.rglob("*.json"))
        if not found:
            raise FileNotFoundError(f"suite {suite!r}: no scene files (*.json) in {root} or its subfolders")
        per_folder: dict[Path, list[Path]] = {}
        for f in found:
            per_folder.setdefault(f.parent, []).append(f)
        for folder_files in per_folder.values():
            files += folder_files[:max_per_folder] if max_per_folder else folder_files
    return files


def parse_kwarg(text: str) -> tuple[str, object]:
    key, _, value = text.partition("=")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m spot_maniskill.suites", description="Write a scene suite.")
    p.add_argument("--env", required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--n", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kwarg", action="append", default=[], help="env kwarg KEY=VALUE (JSON value)")
    args = p.parse_args(argv)
    paths = write_suite(args.env, args.out, args.n, args.seed, **dict(map(parse_kwarg, args.kwarg)))
    print(f"wrote {len(paths)} scenes to {args.out}")


if __name__ == "__main__":
    main()
