"""Collect the held-out metrics of the shipped checkpoints (their manifests) into one file per repo.

    .venv/bin/python benchmarks/model_metrics.py --out benchmarks/results/model_metrics

Writes ``metrics.json`` and ``metrics.md`` with the paper's numbers beside ours. The metrics are the
validation metrics each training run computed on its held-out seeds at its best checkpoint, replaced by
a later `python -m spot_maniskill.evaluate_models` run on the same held-out seeds when its output
``eval_<env>.json`` is in the output folder (e.g. ``--kinds object_suggester dense_head --n 100``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

CHECKPOINTS = Path(__file__).resolve().parents[1] / "assets" / "checkpoints"
PAPER = {
    "object_suggester": "P 0.927 / R 0.926 / F1 0.925 (blocks)",
    "dense_head": "WTA@10 0.062 m / 14° (TAXPose-D, blocks)",
    "taxposed": "WTA@10 0.062 m / 14° (blocks)",
    "mde": "—",
}


def summarise(kind: str, m: dict) -> str:
    if kind == "object_suggester":
        text = f"moved object: P {m['precision']:.3f} / R {m['recall']:.3f} / F1 {m['f1']:.3f}"
        if "free" in m:
            f = m["free"]
            text += (
                f" (precision ceiling {m['moved_precision_ceiling']:.3f}); free objects: "
                f"P {f['precision']:.3f} / R {f['recall']:.3f} / F1 {f['f1']:.3f}"
            )
        return f"{text}; {m['latency_s_per_call']:.3f} s/call"
    if kind in ("dense_head", "taxposed"):
        yaw = "yaw ignored (round)" if m["wta_yaw_deg"] is None else f"{m['wta_yaw_deg']:.1f}° raw yaw"
        split = ""
        if m.get("wta_translation_elevated_m") is not None:
            split = (
                f"; goals on an object/shelf (n={m['n_elevated']}) {m['wta_translation_elevated_m']:.3f} m"
            )
        if m.get("wta_translation_table_m") is not None:
            split += f", random table spots {m['wta_translation_table_m']:.3f} m"
        align = (m.get("adapter_world_frame") or {}).get("stack_yaw_alignment_deg")
        if align is not None:
            a = m["adapter_world_frame"]
            split += (
                f"; stacked cubes' yaw against the block below, after the snap (n={a['n_stacked']}) "
                f"{align:.1f}° (demos {a['stack_yaw_alignment_demo_deg']:.1f}°)"
            )
        modes = {k: v for k, v in (m.get("mode_sampling") or {}).items() if v}
        sampling = f"; modes as planned ({', '.join(f'{k} {v}' for k, v in modes.items())})" if modes else ""
        return (
            f"WTA@{m['k']} {m['wta_translation_m']:.3f} m (median {m['wta_translation_median_m']:.3f}) / "
            f"{yaw}{split}; top-1 {m['top1_translation_m']:.3f} m; {m['latency_s_per_call']:.3f} s/call"
            f"{sampling}"
        )
    if kind == "mde":
        return f"val MSE {m['mse']:.4f}, train loss {m['train_loss_ema']:.4f}, Spearman {m['spearman']:.3f}"
    return json.dumps(m)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/model_metrics"))
    args = p.parse_args()
    rows = []
    for manifest in sorted(CHECKPOINTS.glob("*/*.manifest.json")):
        m = json.loads(manifest.read_text())
        metrics, source = m["metrics"], "training validation"
        evaluated = args.out / f"eval_{m['env']}.json"
        if evaluated.is_file():
            ev = json.loads(evaluated.read_text())["models"].get(m["kind"])
            if ev and "error" not in ev:
                metrics = {**ev, "minutes": m["metrics"].get("minutes")}
                source = "evaluate_models"
        stem = manifest.name.removesuffix(".manifest.json")
        if stem != m["kind"]:  # an alternative checkpoint of the same kind (e.g. mde_teleport)
            metrics, source = m["metrics"], "training validation"
        rows.append(
            {
                "env": m["env"],
                "kind": m["kind"] if stem == m["kind"] else f"{m['kind']} ({stem}.pt)",
                "steps": m["steps"],
                "minutes": m["metrics"].get("minutes"),
                "data": m["data"],
                "metrics": metrics,
                "source": source,
                "command": m["command"],
            }
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "metrics.json").write_text(json.dumps(rows, indent=1))
    lines = [
        "| env | model | train steps (min) | held-out metrics | paper |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['kind']} | {r['steps']} ({r['minutes'] or 0:.0f}) | "
            f"{summarise(r['kind'].split()[0], r['metrics'])} (n={r['metrics'].get('n')}, {r['source']}) | "
            f"{PAPER.get(r['kind'].split()[0], '—')} |"
        )
    floor = args.out / "wta_floor.json"
    if floor.is_file():  # benchmarks/wta_floor.py
        f = json.loads(floor.read_text())["metric_floor"]
        lines += [
            "",
            f"Bayes floor of WTA@10 on the {f['all']['n']} held-out block transitions (`benchmarks/wta_floor.py`: "
            "the best 10 placements per scene under the demos' own random goal distribution): "
            f"{f['all']['floor_m']:.3f} m expected over all goals ({f['all']['conditional_m']:.3f} m for this "
            "sample's goals), below which no model can score. The same placements give "
            f"{f['stack']['conditional_m']:.3f} m on goals on a block (n={f['stack']['n']}) and "
            f"{f['table']['conditional_m']:.3f} m on random table spots (n={f['table']['n']}); all 10 on the "
            f"table would give {f['table']['table_only_m']:.3f} m there.",
        ]
    (args.out / "metrics.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
