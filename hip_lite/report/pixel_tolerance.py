"""How far off, in pixels of the 48 x 64 camera image, can a pick-and-place plan be and still succeed?

A video plan carries positions only as precisely as its pixels: an inverse dynamics that reads it
perfectly still puts the suction cup where the pixels say. So before asking a video model for
precision, ask the scene how much it needs. Walk the oracle's plan of each task; before each
subgoal, carry out a copy of the oracle's waypoints whose pick and place points are moved by
`lateral_px` pixels (in a random direction of the image) and `height_px` pixels of height (up or down
at random), note whether the subgoal held, undo it, and carry out the true plan.
"""
from __future__ import annotations

import argparse
import sys

import matplotlib.pyplot as plt
import numpy as np

from hip_lite.core.figures import load_result, save_result
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.scene import CALIBRATED_DOMAINS, SCENES, active_scene, run_in_scene
from hip_lite.envs import get_domain
from hip_lite.envs.base import Waypoint
from hip_lite.envs.camera import Camera
from hip_lite.envs.oracle import waypoint_states
from hip_lite.envs.robot import actions_from_states

ERRORS_PX = ((0, 0), (1, 0), (2, 0), (0, 1), (0, 2), (1, 1))   # (lateral, height) pixel errors measured


def pixel_jacobian(camera: Camera, point, step: float = 1e-3) -> np.ndarray:
    """(2, 3): image pixels (column, row) per metre of world x, y, z at `point`."""
    point = np.asarray(point, dtype=float)
    centre = np.array(camera.project(point))
    return np.stack([(np.array(camera.project(point + step * axis)) - centre) / step for axis in np.eye(3)], axis=1)


def pixels_per_cm(env_name: str, n_tasks: int = 20, seed: int = 0, split: str = "unseen") -> dict:
    """Median image pixels per cm of lateral (table-plane) and of height motion at the oracle's pick
    points of `n_tasks` tasks' first subgoals: what 1 cm of error looks like to the 48 x 64 camera."""
    domain = get_domain(env_name)
    lateral, height = [], []
    with domain.make_env() as env:
        for task in domain.sample_tasks(split, n_tasks, seed):
            env.reset(task)
            waypoints = env.subgoal_waypoints(env.next_subgoal())
            jacobian = pixel_jacobian(env.camera, waypoints[_grasp_points(waypoints)[0]].position) / 100
            lateral.append(np.sqrt(abs(np.linalg.det(jacobian[:, :2]))))   # the geometric mean of the two axes
            height.append(abs(jacobian[1, 2]))
    return {"lateral_px_per_cm": float(np.median(lateral)), "height_px_per_cm": float(np.median(height))}


def _grasp_points(waypoints: list[Waypoint]) -> tuple[int, int]:
    """Indices of the pick (the suction first on) and the place (off again after it) waypoints."""
    pick = next(i for i, w in enumerate(waypoints) if w.suction)
    place = next(i for i, w in enumerate(waypoints) if i > pick and not w.suction)
    return pick, place


def offset_waypoints(camera: Camera, waypoints: list[Waypoint], lateral_px: float, height_px: float,
                     rng: np.random.Generator) -> list[Waypoint]:
    """The waypoints with pick and place moved by the given pixel errors; the hover points above each move
    sideways with it, so the plan still comes straight down."""
    out = list(waypoints)
    for index in _grasp_points(waypoints):
        point = np.array(waypoints[index].position)
        jacobian = pixel_jacobian(camera, point)
        angle = rng.uniform(0, 2 * np.pi)
        dxy = np.linalg.solve(jacobian[:, :2], lateral_px * np.array([np.cos(angle), np.sin(angle)]))
        dz = rng.choice([-1.0, 1.0]) * height_px / abs(jacobian[1, 2])
        for i, w in enumerate(waypoints):
            if np.linalg.norm(np.array(w.position[:2]) - point[:2]) < 1e-3:    # the point and those above it
                x, y, z = w.position
                out[i] = Waypoint((x + dxy[0], y + dxy[1], z + (dz if i == index else 0.0)), w.suction)
    return out


def success_with_pixel_error(env_name: str, n_tasks: int, lateral_px: float, height_px: float, seed: int = 0,
                             split: str = "unseen", T: int = FRAMES_PER_SUBGOAL) -> tuple[float, int]:
    """(fraction of subgoals that held, subgoals tried) when the oracle's plans are off by the given errors."""
    domain = get_domain(env_name)
    rng = np.random.default_rng([seed, 17])
    held = tried = 0
    with domain.make_env() as env:
        for task in domain.sample_tasks(split, n_tasks, seed):
            env.reset(task)
            for _ in range(domain.max_subgoals):
                if (subgoal := env.next_subgoal()) is None:
                    break
                waypoints = env.subgoal_waypoints(subgoal)
                snap = env.snapshot()
                moved = offset_waypoints(env.camera, waypoints, lateral_px, height_px, rng)
                env.execute(actions_from_states(waypoint_states(env, moved, T)), render=False)
                held, tried = held + env.subgoal_done(subgoal), tried + 1
                env.restore(snap)
                env.execute(actions_from_states(waypoint_states(env, waypoints, T)), render=False)
    return held / max(tried, 1), tried


def tolerance_table(env_name: str, n_tasks: int, errors=ERRORS_PX, seed: int = 0) -> list[dict]:
    """`success_with_pixel_error` for each (lateral, height) pixel error."""
    rows = []
    for lateral, height in errors:
        rate, tried = success_with_pixel_error(env_name, n_tasks, lateral, height, seed)
        rows.append({"lateral_px": lateral, "height_px": height, "success": rate, "subgoals": tried})
    return rows


def tolerance_figure(tables: dict):
    """One panel per domain: the fraction of subgoals held at each pixel error, one bar per scene."""
    fig, axes = plt.subplots(1, len(tables), figsize=(5.2 * len(tables), 3.1), sharey=True, squeeze=False)
    for ax, (env_name, by_scene) in zip(axes[0], tables.items()):
        errors = [(r["lateral_px"], r["height_px"]) for r in by_scene["legacy"]]
        width = 0.8 / len(by_scene)
        for k, (scene, rows) in enumerate(by_scene.items()):
            held = {(r["lateral_px"], r["height_px"]): r["success"] for r in rows}
            ax.bar(np.arange(len(errors)) + (k - (len(by_scene) - 1) / 2) * width,
                   [held.get(e, np.nan) for e in errors], width, label=scene)
        ax.set_xticks(range(len(errors)), [f"{a}, {b}" for a, b in errors])
        ax.set_xlabel("pixel error of the plan (lateral, height)")
        ax.set_title(env_name)
    axes[0][0].set_ylabel("subgoals that still hold")
    axes[0][-1].legend(title="scene", fontsize=8)
    fig.tight_layout()
    return fig


def record(env_name: str, rows: list[dict], n_tasks: int) -> None:
    """Add this process's scene's table to the committed `figures/pixel_tolerance.result.json`."""
    tables = load_result("pixel_tolerance", "full") or {}
    tables.setdefault(env_name, {})[active_scene()] = rows
    save_result(tables, "pixel_tolerance", "full", seeds=[0], tasks={"unseen": n_tasks}, notebook="00_environments")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hip_lite.report.pixel_tolerance",
                                     description="how far off a plan may be, per scene; writes figures/pixel_tolerance.result.json")
    parser.add_argument("--tasks", type=int, default=20, help="unseen tasks per domain")
    parser.add_argument("--here", action="store_true", help="only this process's scene")
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    if not args.here:
        for scene in SCENES:
            if run_in_scene(scene, "hip_lite.report.pixel_tolerance", [*argv, "--here"]):
                sys.exit(1)
        return
    for env_name in CALIBRATED_DOMAINS:
        rows = tolerance_table(env_name, args.tasks)
        record(env_name, rows, args.tasks)
        print(env_name, active_scene(), " ".join(f"{r['lateral_px']},{r['height_px']} px: {r['success']:.2f}" for r in rows))


if __name__ == "__main__":
    main()
