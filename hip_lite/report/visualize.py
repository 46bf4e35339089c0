"""Pictures of tasks and episodes: frame strips, image grids, GIF animations, a task browser."""
from __future__ import annotations

import textwrap
from dataclasses import replace
from pathlib import Path

import ipywidgets as widgets
import matplotlib.pyplot as plt
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from hip_lite.envs.camera import Camera
from hip_lite.visual.guidance import HIP_SETTING
from hip_lite.visual.video_metrics import video_measure


def frame_strip(frames: np.ndarray, n: int = 8, ax=None, title: str | None = None):
    """Show n evenly spaced frames of a (T,H,W,3) clip side by side on one axis."""
    idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    strip = np.concatenate([np.pad(frames[i], ((0, 0), (0, 2), (0, 0)), constant_values=255) for i in idx], axis=1)
    if ax is None:
        _, ax = plt.subplots(figsize=(1.3 * len(idx), 1.3))
    ax.imshow(strip)
    ax.set_xticks([(i + 0.5) * (frames.shape[2] + 2) for i in range(len(idx))], [f"t={i + 1}" for i in idx],
                  fontsize=7)
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)
    return ax


def _panel(frame: np.ndarray | None, label: str, zoom: int, size: tuple[int, int]) -> Image.Image:
    h, w = size
    if frame is None:
        img = Image.new("RGB", (w * zoom, h * zoom), (60, 60, 60))
        ImageDraw.Draw(img).text((6, h * zoom // 2 - 6), "no video plan", fill=(220, 220, 220),
                                 font=ImageFont.load_default())
    else:
        img = Image.fromarray(frame).resize((w * zoom, h * zoom), Image.NEAREST)
    canvas = Image.new("RGB", (img.width, img.height + 16), (255, 255, 255))
    canvas.paste(img, (0, 16))
    ImageDraw.Draw(canvas).text((4, 2), label, fill=(0, 0, 0), font=ImageFont.load_default())
    return canvas


def compose_frames(columns: dict[str, list], captions: list[str], zoom: int = 4) -> list[Image.Image]:
    """Side-by-side panels per time step: `columns` maps a panel title to frames (or None)."""
    length = len(captions)
    sample = next(f for frames in columns.values() for f in frames if f is not None)
    out = []
    for t in range(length):
        panels = [_panel(frames[t], title, zoom, sample.shape[:2]) for title, frames in columns.items()]
        width = sum(p.width for p in panels) + 4 * (len(panels) - 1)
        image = Image.new("RGB", (width, panels[0].height + 18), (255, 255, 255))
        x = 0
        for panel in panels:
            image.paste(panel, (x, 0))
            x += panel.width + 4
        ImageDraw.Draw(image).text((4, panels[0].height + 3), captions[t], fill=(0, 0, 0),
                                   font=ImageFont.load_default())
        out.append(image)
    return out


def write_gif(images: list[Image.Image], path: str | Path, fps: float = 8.0) -> Path:
    """Save PIL images as a looping GIF."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def episode_animation(clips, goal: str, zoom: int = 4) -> list[Image.Image]:
    """Observation x_{i,1} | video plan | execution, one subgoal after another."""
    observation, plan, execution, captions = [], [], [], []
    for i, clip in enumerate(clips):
        T = len(clip.frames)
        observation += [clip.frames[0]] * T
        plan += list(clip.video_plan) if clip.video_plan is not None else [None] * T
        execution += list(clip.frames)
        captions += [f"{i + 1}: {clip.subgoal}"] * T
    columns = {"observation x_i,1": observation, "video plan": plan, "execution": execution}
    images = compose_frames(columns, captions, zoom)
    goal_bar = Image.new("RGB", (images[0].width, 16), (235, 235, 245))
    ImageDraw.Draw(goal_bar).text((4, 2), f"goal: {goal}", fill=(0, 0, 0), font=ImageFont.load_default())
    framed = []
    for image in images:
        canvas = Image.new("RGB", (image.width, image.height + 16), (255, 255, 255))
        canvas.paste(goal_bar, (0, 0))
        canvas.paste(image, (0, 16))
        framed.append(canvas)
    return framed


def plans_and_executions(clips, n: int = 8):
    """For each executed subgoal of a recorded episode, its video plan above the frames the robot then saw."""
    fig, axes = plt.subplots(2 * len(clips), 1, figsize=(10.4, 1.45 * 2 * len(clips)), squeeze=False)
    for i, clip in enumerate(clips):
        frame_strip(clip.video_plan, n, axes[2 * i, 0], title=f'video plan for "{clip.subgoal}"')
        frame_strip(clip.frames, n, axes[2 * i + 1, 0], title="executed")
    fig.tight_layout()
    return fig


def image_grid(images, titles=None, ncols: int = 4, scale: float = 2.2):
    """A figure of images in a grid, each with an optional (wrapped) title."""
    nrows = int(np.ceil(len(images) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(scale * ncols * 4 / 3, scale * nrows * 1.25), squeeze=False)
    for i, ax in enumerate(axes.flat):
        ax.axis("off")
        if i < len(images):
            ax.imshow(images[i])
            if titles:
                ax.set_title("\n".join(textwrap.wrap(titles[i], 34)), fontsize=7)
    fig.tight_layout()
    return fig


def labelled_scene(domain, task, zoom: int = 5):
    """A task's first frame beside the same view rendered `zoom` times larger, each object named where it stands
    (the dirty one marked): at 48 x 64 pixels an object is a few pixels wide, too small to tell which is which."""
    small_camera = Camera()
    camera = replace(small_camera, height=zoom * small_camera.height, width=zoom * small_camera.width)
    with domain.make_env(camera=camera) as env:
        large = env.reset(task)
        where = {name: camera.project(env.pose(body)[:3]) for name, body in env.body_of.items()}
        dirty = set(env.dirty)
    small = np.asarray(Image.fromarray(large).resize((small_camera.width, small_camera.height), Image.BILINEAR))
    fig, (ax_small, ax_large) = plt.subplots(1, 2, figsize=(10.5, 3.9), gridspec_kw={"width_ratios": [1, 2.2]})
    ax_small.imshow(small)
    ax_small.set_title(f"what the models see ({small_camera.height} x {small_camera.width})", fontsize=8)
    ax_large.imshow(large)
    ax_large.set_title(f"the same view, {zoom}x (bold: the goal's objects; grey: distractors)", fontsize=8)
    fig.suptitle(f"goal: {domain.goal_text(task)}", fontsize=9)
    placed = []
    for name, (col, row) in where.items():
        label = name + (" (dirty)" if name in dirty else "")
        x, y = _free_spot(col, row, 4.2 * zoom / 5 * len(label), 10.0 * zoom / 5, placed)   # 7 pt text at this size
        target = name in task.targets
        ax_large.annotate(label, (col, row), xytext=(x, y), textcoords="data", ha="center", va="center", fontsize=7,
                          color="black" if target else "dimgray", fontweight="bold" if target else "normal",
                          bbox=dict(boxstyle="round,pad=0.15", fc="white", alpha=0.75, lw=0))
    for ax in (ax_small, ax_large):
        ax.axis("off")
    fig.tight_layout()
    return fig


def _free_spot(col: float, row: float, width: float, height: float, placed: list) -> tuple[float, float]:
    """Where a label of this size (image pixels) goes near (col, row): below, above, right or left of it, the first
    that overlaps no label already `placed` (appended to it); below when none is free."""
    gap = height + 3
    spots = [(col, row + gap), (col, row - gap), (col + width / 2 + 8, row), (col - width / 2 - 8, row)]
    free = [(x, y) for x, y in spots
            if all(abs(x - px) > (width + pw) / 2 or abs(y - py) > (height + ph) / 2 for px, py, pw, ph in placed)]
    x, y = (free or spots)[0]
    placed.append((x, y, width, height))
    return x, y


def episode_figure(clips, goal: str, frames_per_subgoal: int = 6, note: str | None = None):
    """One row per executed subgoal: a strip of its frames, titled with the subgoal; `note` goes under the goal."""
    fig, axes = plt.subplots(len(clips), 1, figsize=(1.35 * frames_per_subgoal, 1.45 * len(clips)), squeeze=False)
    for i, (clip, ax) in enumerate(zip(clips, axes[:, 0])):
        frame_strip(clip.frames, frames_per_subgoal, ax=ax, title=f"subgoal {i + 1}: {clip.subgoal}")
    fig.suptitle(f"goal: {goal}" + (f"\n{note}" if note else ""), fontsize=9)
    fig.tight_layout()
    return fig


def plot_states(states: np.ndarray, actions: np.ndarray | None = None):
    """Joint angles and suction over one subgoal (and the actions, if given)."""
    ncols = 2 if actions is not None else 1
    fig, axes = plt.subplots(1, ncols, figsize=(5 * ncols, 2.8), squeeze=False)
    t = np.arange(1, len(states) + 1)
    for j in range(6):
        axes[0, 0].plot(t, states[:, j], label=f"joint {j + 1}")
    axes[0, 0].step(t, states[:, 6], "k--", where="post", label="suction")
    axes[0, 0].set(xlabel="t", ylabel="s_t (rad / on-off)", title="robot state s_t")
    axes[0, 0].legend(fontsize=6, ncol=2)
    if actions is not None:
        for j in range(6):
            axes[0, 1].plot(t[:-1], actions[:, j])
        axes[0, 1].set(xlabel="t", ylabel="a_t[:6] (rad)", title="action a_t = s_{t+1} - s_t")
    fig.tight_layout()
    return fig


def task_browser(domain, split: str = "unseen", n: int = 50, seed: int = 0):
    """An ipywidgets browser: pick a split and a task (counted from 1, as the plan scrubber counts), see its
    first observation, goal and plan."""
    env = domain.make_env()

    def show(split=split, task=1):
        drawn = domain.sample_tasks(split, n, seed)[task - 1]
        obs = env.reset(drawn)
        fig, ax = plt.subplots(figsize=(4, 3))
        ax.imshow(obs)
        ax.axis("off")
        ax.set_title(f"{split} task {task} of {n}: {domain.goal_text(drawn)}", fontsize=7, wrap=True)
        plt.show()
        print("plan:\n  " + "\n  ".join(env.plan()))

    return widgets.interactive(show, split=["seen", "unseen"], task=widgets.IntSlider(1, 1, n))


def plan_strips(plans: np.ndarray, truths: np.ndarray, subgoals: list[str], n: int = 8,
                outcomes: list[str] | None = None):
    """For each case, the generated plan above the oracle's trajectory from the same start (static figure);
    `outcomes`: what executing each plan did (plan_evaluation.follow_plans), shown in its title."""
    fig, axes = plt.subplots(2 * len(plans), 1, figsize=(1.3 * n, 1.45 * 2 * len(plans)))
    outcomes = outcomes if outcomes is not None else [None] * len(plans)
    for i, (plan, truth, subgoal, outcome) in enumerate(zip(plans, truths, subgoals, outcomes)):
        executed = f" (executed: {outcome})" if outcome else ""
        frame_strip(plan, n, axes[2 * i], title=f'"{subgoal}": generated plan{executed}')
        frame_strip(truth, n, axes[2 * i + 1], title="oracle trajectory from the same start")
    fig.tight_layout()
    return fig


def plan_scrubber(plans: np.ndarray, truths: np.ndarray, subgoals: list[str]):
    """An ipywidgets scrubber: pick a case and a frame, see the plan's frame beside the oracle's. Both sliders
    count from 1, as the titles (and the paper's x_{i,1}, ..., x_{i,T}) do."""
    def show(case=1, t=1):
        fig, axes = plt.subplots(1, 2, figsize=(6, 2.4))
        for ax, video, label in zip(axes, (plans[case - 1], truths[case - 1]), ("generated plan", "oracle")):
            ax.imshow(video[t - 1])
            ax.set_title(f"{label}, t={t} of {len(video)}", fontsize=8)
            ax.axis("off")
        fig.suptitle(f"case {case}: {subgoals[case - 1]}", fontsize=8)
        plt.show()

    return widgets.interactive(show, case=widgets.IntSlider(1, 1, len(plans)),
                               t=widgets.IntSlider(1, 1, plans.shape[1]))


def grounding_overlays(observations: np.ndarray, maps: np.ndarray, subgoals: list[str], ncols: int = 4):
    """Each observation with where the grounding head looks: its pick map (black, x at the peak) and
    its place map (white, o at the peak) as contours at half their peak; `maps` (B, >=2, 12, 16) are
    softmaxes over the 4 x 4-pixel latent cells. Contours, not tints: the scene uses most colours."""
    rows = -(-len(observations) // ncols)
    fig, axes = plt.subplots(rows, ncols, figsize=(3.2 * ncols, 2.7 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, frame, m, subgoal in zip(axes.flat, observations, maps, subgoals):
        ax.imshow(frame)
        centres = np.arange(m.shape[-1]) * 4 + 1.5, np.arange(m.shape[-2]) * 4 + 1.5   # cell centres in pixels
        for cell_map, colour, marker in ((m[0], "black", "x"), (m[1], "white", "o")):
            ax.contour(*centres, cell_map / cell_map.max(), levels=[0.5], colors=colour, linewidths=1.2)
            row, col = np.unravel_index(cell_map.argmax(), cell_map.shape)
            ax.plot(centres[0][col], centres[1][row], marker, color=colour, ms=7, mew=2, mfc="none")
        ax.set_title(subgoal, fontsize=8)
    fig.tight_layout()
    return fig


OUTCOME_COLOURS = {"done": "tab:green", "misplaced": "tab:orange", "wrong object": "tab:red", "no grasp": "0.6"}


def outcome_bars(rows: dict[str, dict], ax=None, title: str | None = None):
    """One horizontal stacked bar per row: the fraction of plans per outcome (plan_evaluation.OUTCOMES),
    e.g. {"omega=4, omega'=1": {"done": 0.04, "misplaced": 0.3, ...}, ...}."""
    ax = ax or plt.subplots(figsize=(8, 0.45 * len(rows) + 1.0))[1]
    names = list(rows)[::-1]                     # the first row on top
    left = np.zeros(len(names))
    for outcome, colour in OUTCOME_COLOURS.items():
        width = np.array([rows[n].get(outcome, 0.0) for n in names])
        ax.barh(names, width, left=left, color=colour, label=outcome)
        left += width
    ax.set(xlim=(0, 1), xlabel="fraction of plans")
    ax.legend(ncol=4, fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    if title:
        ax.set_title(title, fontsize=9, pad=22)
    return ax


def plan_quality_figure(committed: dict):
    """Notebook 03's committed training curve (`plan_evaluation.snapshot_curve`) against CPU minutes: plan
    success (points kept from an earlier run hollow), the video score (`video_metrics.video_measure`), pick and
    place error, what the plans did;
    in every panel a dotted line where grounding starts and, where the curve joins an earlier run's points
    to this run's (`results.with_earlier_points`: the two may plan differently, e.g. with other grounding
    maps), a dash-dotted line where this run's points begin."""
    c, hip = committed["training_curve"], committed["settings"][HIP_SETTING]
    minutes = [p["cpu_minutes"] for p in c]
    fig, (ax0, ax1, ax2, ax3) = plt.subplots(1, 4, figsize=(16, 3))
    ax0.plot(minutes, [p["plan_success"] for p in c], "o-")
    earlier = [p for p in c if "measured_at" in p]     # kept from an earlier run (results.with_earlier_points)
    if earlier:
        ax0.plot([p["cpu_minutes"] for p in earlier], [p["plan_success"] for p in earlier], "o", color="tab:blue",
                 mfc="white", label=f"measured at {earlier[0]['measured_at'][:7]}")
        ax0.legend(fontsize=7, loc="center left")
    ax0.set(xlabel="CPU minutes of diffusion training", ylabel="plan success", ylim=(0, 1.02), title="plan success")
    key, shuffled, label = video_measure(committed)
    scored = [p for p in c if key in p]     # points kept from a run that scored its videos another way have none
    ax1.plot([p["cpu_minutes"] for p in scored], [p[key] for p in scored], "o-")
    ax1.axhline(committed[shuffled], color="gray", ls="--", label="shuffled real frames")
    ax1.set(xlabel="CPU minutes of diffusion training", ylabel=label, title=label, ylim=(0, None))
    ax1.legend(fontsize=8)
    if "pick_error_cm" in c[0]:
        ax2.plot(minutes, [p["pick_error_cm"] for p in c], "o-", label="pick")
        ax2.plot(minutes, [p["place_error_cm"] for p in c], "s-", label="place")
        ax2.axhline(hip["shuffled_pick_error_cm"], color="tab:blue", ls="--", lw=1, label="pick, another case's oracle")
        ax2.axhline(hip["shuffled_place_error_cm"], color="tab:orange", ls="--", lw=1, label="place, another case's oracle")
        ax2.set(xlabel="CPU minutes of diffusion training", ylabel="median error (cm)", title="pick and place error",
                ylim=(0, None))
        ax2.legend(fontsize=7)
    if "outcomes" in c[0]:     # what the plans did, stacked: done at the bottom
        fractions = [[p["outcomes"][o] for p in c] for o in OUTCOME_COLOURS]
        ax3.stackplot(minutes, fractions, labels=list(OUTCOME_COLOURS), colors=list(OUTCOME_COLOURS.values()))
        ax3.set(xlabel="CPU minutes of diffusion training", ylabel="fraction of plans", ylim=(0, 1),
                xlim=(minutes[0], minutes[-1]), title="what the plans did")
        ax3.legend(fontsize=7, loc="upper left")
    else:
        ax3.axis("off")
    grounded = [p["cpu_minutes"] for p in c if p.get("grounded")]
    this_run = [p["cpu_minutes"] for p in c if "measured_at" not in p] if earlier else []
    for ax in (ax0, ax1, ax2, ax3):
        if not ax.axison:
            continue
        if grounded:
            ax.axvline(grounded[0], color="k", ls=":", lw=1)
            ax.text(grounded[0], 0.97, " grounding on", fontsize=7, va="top", transform=ax.get_xaxis_transform())
        if this_run:
            ax.axvline(this_run[0], color="tab:purple", ls="-.", lw=1)
            ax.text(this_run[0], 0.85, " this run", fontsize=7, va="top", color="tab:purple",
                    transform=ax.get_xaxis_transform())
    fig.suptitle(f"plan quality vs training time ({committed['cases']} unseen subgoals, full scale)", fontsize=10)
    fig.tight_layout()
    return fig


def success_chart(rows: list[dict]):
    """Bars of success (%, standard error over seeds) per domain and planner and split (`results.success_summary`
    rows), the paper's number as a black mark and the do-nothing floor, where a domain has one, as a grey mark."""
    fig, ax = plt.subplots(figsize=(11, 3.6))
    labelled = set()
    for i, r in enumerate(rows):
        for j, split in enumerate(("seen", "unseen")):
            if split not in r:
                continue
            x = i + 0.2 * (2 * j - 1)
            ax.bar(x, r[split][0], 0.38, yerr=r[split][1], color=["tab:blue", "tab:orange"][j],
                   label=split if split not in labelled else None)
            labelled.add(split)
            for key, style, label in ((f"paper_{split}", dict(color="k"), "paper"),
                                      (f"do_nothing_{split}", dict(color="0.55"), "doing nothing")):
                if r.get(key):
                    ax.plot(x, r[key][0], "_", markersize=18, mew=2, label=label if label not in labelled else None,
                            **style)
                    labelled.add(label)
    ax.set_xticks(range(len(rows)), [f"{r['env']}\n{r['planner']}" for r in rows], fontsize=7, rotation=25, ha="right")
    ax.set(ylabel="success (%)", ylim=(0, 100))
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return fig
