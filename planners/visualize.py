"""Pictures of a search: the expanded search graph and the plan graph as DOT (rendered with graphviz
``dot`` when it is installed, else drawn with matplotlib), and a strip of the predicted point cloud
after each plan step. Matplotlib runs headless (Agg)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

from spot_maniskill.planners.plan import Plan


def _label(plan: Plan, node) -> str:
    cls = plan.initial.classes if plan.initial is not None else {}
    what = "start" if node.moved is None else f"{cls.get(node.moved, node.moved)}"
    return f"#{node.id} {what}\\nf={node.f:.2f} g={node.g:.2f} h={node.h:.2f}"


def search_graph_dot(plan: Plan, expanded_only: bool = True, max_nodes: int = 2000) -> str:
    """DOT of the search tree: expanded nodes (plus plan and goal nodes); plan edges in bold red."""
    nodes = plan.search_graph
    keep = [n for n in nodes if (n.expanded or n.in_plan or n.goal or not expanded_only)][:max_nodes]
    ids = {n.id for n in keep}
    lines = ["digraph search {", '  node [shape=box, fontsize=9, style=filled, fillcolor="#f4f4f4"];']
    for n in keep:
        fill = "#ffd966" if n.goal else ("#f8cecc" if n.in_plan else ("#dae8fc" if n.expanded else "#f4f4f4"))
        lines.append(f'  n{n.id} [label="{_label(plan, n)}", fillcolor="{fill}"];')
    for n in keep:
        if n.parent is not None and n.parent in ids:
            style = " [color=red, penwidth=2.5]" if n.in_plan else ""
            lines.append(f"  n{n.parent} -> n{n.id}{style};")
    lines.append("}")
    return "\n".join(lines)


def plan_graph_dot(plan: Plan) -> str:
    """DOT of the plan alone: start -> step 1 -> ... with each step's description and cost."""
    lines = ["digraph plan {", "  rankdir=LR;", "  node [shape=box, fontsize=10];", '  s0 [label="start"];']
    for i, step in enumerate(plan.steps):
        desc = plan.describe_step(i).replace('"', "'")
        lines.append(f'  s{i + 1} [label="{i + 1}: {desc}\\ng_step={step.costs.get("g_step", 0):.2f}"];')
        lines.append(f"  s{i} -> s{i + 1} [color=red, penwidth=2.5];")
    lines.append("}")
    return "\n".join(lines)


def _tree_layout(plan: Plan, keep: list) -> dict[int, tuple[float, float]]:
    """Simple tidy layout: x = order of leaves under each subtree, y = -depth."""
    ids = {n.id for n in keep}
    by_id = {n.id: n for n in keep}
    kids: dict[int, list[int]] = {n.id: [] for n in keep}
    for n in keep:
        if n.parent is not None and n.parent in ids:
            kids[n.parent].append(n.id)
    pos: dict[int, tuple[float, float]] = {}
    counter = [0.0]

    def place(i: int) -> float:
        if not kids[i]:
            x = counter[0]
            counter[0] += 1
        else:
            x = float(np.mean([place(c) for c in kids[i]]))
        pos[i] = (x, -by_id[i].depth)
        return x

    for n in keep:
        if n.parent is None or n.parent not in ids:
            place(n.id)
    return pos


def render_graph(plan: Plan, path: str | Path, which: str = "search", engine: str | None = "auto") -> Path:
    """Render the search (or ``which="plan"``) graph to ``path`` (.png/.svg/.pdf). Uses graphviz ``dot``
    when available (``engine="auto"``), else a matplotlib drawing. Also writes ``<stem>.dot``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    dot = search_graph_dot(plan) if which == "search" else plan_graph_dot(plan)
    path.with_suffix(".dot").write_text(dot)
    exe = shutil.which("dot") if engine == "auto" else None
    if exe:
        fmt = path.suffix.lstrip(".") or "png"
        subprocess.run([exe, f"-T{fmt}", "-o", str(path)], input=dot.encode(), check=True, timeout=120)
        return path
    return _render_matplotlib(plan, path, which)


def _render_matplotlib(plan: Plan, path: Path, which: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if which == "search":
        keep = [n for n in plan.search_graph if n.expanded or n.in_plan or n.goal]
    else:
        keep = [n for n in plan.search_graph if n.in_plan]
    pos = _tree_layout(plan, keep)
    fig, ax = plt.subplots(figsize=(min(max(6, 0.4 * len(keep)), 40), 5))
    for n in keep:
        if n.parent in pos:
            (x0, y0), (x1, y1) = pos[n.parent], pos[n.id]
            ax.plot([x0, x1], [y0, y1], color="red" if n.in_plan else "#999999", lw=2.5 if n.in_plan else 0.7)
    for n in keep:
        x, y = pos[n.id]
        colour = "#ffd966" if n.goal else ("#f8cecc" if n.in_plan else "#dae8fc")
        ax.scatter([x], [y], s=60, c=colour, edgecolors="k", zorder=3)
        if n.in_plan or len(keep) <= 12:
            ax.annotate(_label(plan, n).replace("\\n", "\n"), (x, y), fontsize=6, ha="center", va="bottom")
    ax.set_axis_off()
    ax.set_title(
        f"{which} graph ({plan.config}, {plan.stats.expanded} expanded, {plan.stats.generated} generated)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_plan_strip(plan: Plan, path: str | Path, max_points: int = 4000, seed: int = 0) -> Path:
    """One 3-D panel per state (start, after step 1, ...) of the predicted cloud, drawn with the project's
    cloud plot (`spot_maniskill.plotting.plot_cloud`)."""
    import matplotlib.pyplot as plt

    from spot_maniskill.plotting import plot_cloud

    if plan.initial is None:
        raise ValueError("plan has no initial cloud to draw")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(plan.steps) + 1
    fig = plt.figure(figsize=(3.2 * n, 3.4))
    rng = np.random.default_rng(seed)
    sel = np.sort(rng.choice(len(plan.initial), size=min(max_points, len(plan.initial)), replace=False))
    for s in range(n):
        ax = fig.add_subplot(1, n, s + 1, projection="3d")
        title = "start" if s == 0 else plan.describe_step(s - 1)
        plot_cloud(ax, plan.cloud_after(s).select(sel), title=title)
        ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
        ax.set_xlabel(""), ax.set_ylabel(""), ax.set_zlabel("")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
