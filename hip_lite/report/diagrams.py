"""The HiP overview diagram (paper Figure 2), drawn with matplotlib patches only."""
from __future__ import annotations

import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

COLOURS = {"input": "#eeeeee", "task": "#dbe9f6", "visual": "#e2f0d9", "action": "#fde9d9", "env": "#f2f2f2"}


def _box(ax, x, y, w, h, colour, title, lines=(), note=None):
    """A rounded box with a bold title, body lines and an optional small 'paper -> hip_lite' note."""
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.08",
                                fc=colour, ec="#333333", lw=1.2))
    ax.text(x + w / 2, y + h - 0.17, title, ha="center", va="top", fontsize=11, weight="bold")
    for i, line in enumerate(lines):
        ax.text(x + w / 2, y + h - 0.55 - 0.3 * i, line, ha="center", va="top", fontsize=9)
    if note:
        ax.text(x + w / 2, y + 0.1, note, ha="center", va="bottom", fontsize=7.5, color="#555555",
                style="italic")


def _arrow(ax, start, end, label=None, dashed=False, rad=0.0, label_xy=None, colour="#333333"):
    """An arrow from `start` to `end`, optionally curved, dashed and labelled."""
    ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=14, lw=1.3, color=colour,
                                 linestyle="--" if dashed else "-", connectionstyle=f"arc3,rad={rad}",
                                 shrinkA=2, shrinkB=2))
    if label:
        lx, ly = label_xy or ((start[0] + end[0]) / 2, (start[1] + end[1]) / 2 + 0.12)
        ax.text(lx, ly, label, ha="center", va="bottom", fontsize=8.5, color=colour)


def hip_overview_figure() -> plt.Figure:
    """Draw HiP's three levels (task, visual, action planning) with the refinement feedback loops."""
    fig, ax = plt.subplots(figsize=(12.3, 4.8))
    ax.set_xlim(0, 12.3)
    ax.set_ylim(-0.2, 4.75)
    ax.axis("off")
    y, h, w = 1.3, 2.3, 2.9  # level boxes: bottom, height, width
    _box(ax, 0.1, 2.65, 1.45, 0.95, COLOURS["input"], "Goal $g$", ["\"pack the mouse,\n sneakers, ...\""])
    _box(ax, 0.1, 1.3, 1.45, 0.95, COLOURS["input"], "Observation $x_t$", ["(camera image)"])
    _box(ax, 2.0, y, w, h, COLOURS["task"], "Task planning",
         ["LM proposes $M$ subgoals", "$w_1, \\ldots, w_M \\sim p_\\theta(w\\,|\\,g)$",
          "classifier $f_\\phi(x_t, \\{w_j\\}, g)$", "grounds them in the image"],
         "GPT-3.5 → small causal transformer LM\ntrained on text\nFlan-T5 → frozen LM encoder")
    _box(ax, 5.65, y, w, h, COLOURS["visual"], "Visual planning",
         ["video diffusion", "$\\tau_x \\sim p_\\phi(\\tau_x\\,|\\,w, x_t)$",
          "guided by $\\nabla \\log g_\\psi(1\\,|\\,\\tau_x)$"],
         "PVDM video diffusion → small tri-plane\nlatent video diffusion")
    _box(ax, 9.3, y, w - 0.2, h, COLOURS["action"], "Action planning",
         ["inverse dynamics", "$a_t \\sim p_\\psi(a_t\\,|\\,x_t, \\hat{x}_{t+1})$"],
         "VC-1 / ResNet → small ViT/ResNet\ninverse dynamics")
    _box(ax, 9.3, -0.15, w - 0.2, 0.85, COLOURS["env"], "Environment", ["executes $a_t$"])
    # forward pass: inputs -> task -> visual -> action -> environment
    _arrow(ax, (1.6, 3.1), (2.0, 2.75))
    _arrow(ax, (1.6, 1.8), (2.0, 2.15))
    _arrow(ax, (4.95, 2.6), (5.6, 2.6), "subgoal $w$")
    _arrow(ax, (8.6, 2.6), (9.25, 2.6), "video $\\tau_x$")
    _arrow(ax, (10.7, 1.25), (10.7, 0.75), "actions $a_t$", label_xy=(11.45, 0.9))
    # closed loop: the environment returns a new observation
    _arrow(ax, (9.25, 0.28), (0.85, 1.25), "new observation $x_{t+1}$", rad=-0.12, label_xy=(4.6, 0.05))
    # iterative refinement: downstream likelihoods feed back into the level above
    red = "#b03030"
    _arrow(ax, (6.6, 3.65), (3.9, 3.65), "visual feasibility: $f_\\phi \\approx p(x|w,g)/p(x|g)$",
           dashed=True, rad=0.35, label_xy=(5.25, 4.28), colour=red)
    _arrow(ax, (10.2, 3.65), (7.6, 3.65), "action feasibility: $g_\\psi(\\tau_x)$",
           dashed=True, rad=0.35, label_xy=(8.9, 4.28), colour=red)
    ax.text(0.1, 4.6, "dashed: iterative refinement", ha="left", va="top", fontsize=8, color=red)
    ax.text(0.1, 4.3, "small italic: paper model → hip_lite stand-in", ha="left", va="top", fontsize=8,
            color="#555555", style="italic")
    fig.tight_layout()
    return fig
