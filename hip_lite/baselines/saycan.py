"""SayCan (Table 1, paint-block and object-arrange): the LM's candidates, each weighed by a pick-and-place skill's
affordance, and the chosen skill executed by a motion planner.

As in the paper's appendix, the skill is CLIPort-like: a fully convolutional network from the frame and the
subgoal's words to a pick and a place heatmap over the frame's pixels, trained on the demonstrations (the pixel
where the oracle's suction switched on, and the surface under where it let go). It has no value function, so
its **unnormalised logits are the affordance** (the grounded-decoding recipe the paper follows): a candidate
scores log p_LLM(w | g) + max pick logit + max place logit, and the best one runs. A scripted motion planner
then carries it out: it reads the depth at the two pixels (the paper gives CLIPort an RGB-D view; ours is the
same fixed camera's depth), turns them into table points and moves the cup through the oracle's six waypoints.

What the skill knows that HiP's levels do not: it outputs *positions*, and its motion is scripted: the
precision a video plan must reach pixel by pixel, here a depth lookup and inverse kinematics provide.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hip_lite.action.encoders import to_float_images
from hip_lite.baselines import recipe
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.text import SubgoalTokens, TextEncoder
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.envs.base import Waypoint
from hip_lite.envs.camera import Camera
from hip_lite.envs.datasets import load_dataset
from hip_lite.envs.robot import N_JOINTS
from hip_lite.visual.grounding import kinematics

CODE_VERSION = "saycan-1"
DOMAINS = ("paint-block", "object-arrange")   # the paper runs it where its primitive, pick and place, exists
PLACE_MARGIN = 0.004          # the oracle's: the cup lets go this high above where the object comes to rest


@dataclass(frozen=True)
class SayCanConfig:
    env: str = "paint-block"
    train_tasks: int = 1000    # the same demonstrations as HiP's levels and the other baselines
    width: int = 16            # channels of the network's first stage (x2, x4 below)
    steps: int = 3000
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0


saycan_config = recipe.scaled_config(SayCanConfig)   # (env, scale) -> its config


def _block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1), nn.GroupNorm(8, c_out), nn.SiLU(),
                         nn.Conv2d(c_out, c_out, 3, 1, 1), nn.GroupNorm(8, c_out), nn.SiLU())


class AffordanceNet(nn.Module):
    """(frame, w's word states) -> pick and place logits over the frame's pixels (B, 2, H, W).

    A small U-Net: one convolution at full resolution, two blocks down (24x32, 12x16), one back up, and at full
    resolution again two convolutions to the logits (0.4 CPU-s per step of 32 at width 16, 1.1 at width 32:
    measured on this machine). The words enter pooled by two learned queries (one reads what to pick, one where to
    place) and are mixed into every stage by FiLM (CLIPort fuses its language features into its decoder the
    same way)."""

    def __init__(self, cfg: SayCanConfig, text_dim: int):
        super().__init__()
        self.cfg, w = cfg, cfg.width
        self.queries = nn.Parameter(torch.randn(2, text_dim) * text_dim ** -0.5)
        self.stem = nn.Sequential(nn.Conv2d(5, w, 3, 1, 1), nn.SiLU())
        self.down = nn.ModuleList([_block(w, 2 * w, 2), _block(2 * w, 4 * w, 2)])
        self.up = _block(6 * w, 2 * w)
        self.widths = [w, 2 * w, 4 * w, 2 * w]
        self.film = nn.Linear(2 * text_dim, 2 * sum(self.widths))
        self.head = nn.Sequential(nn.Conv2d(3 * w, w, 3, 1, 1), nn.SiLU(), nn.Conv2d(w, 2, 1))

    def text(self, words: torch.Tensor, word_mask: torch.Tensor) -> torch.Tensor:
        """(B, 2*text_dim): the words pooled by the pick query and by the place query."""
        scores = torch.einsum("qd,bld->bql", self.queries, words) / words.shape[-1] ** 0.5
        weights = scores.masked_fill(~word_mask[:, None], float("-inf")).softmax(-1)
        return torch.einsum("bql,bld->bqd", weights, words).flatten(1)

    def forward(self, images: torch.Tensor, words: torch.Tensor, word_mask: torch.Tensor) -> torch.Tensor:
        x = to_float_images(images)
        B, _, H, W = x.shape
        yy, xx = torch.meshgrid(torch.linspace(-1, 1, H), torch.linspace(-1, 1, W), indexing="ij")
        x = torch.cat([x, yy.expand(B, 1, H, W), xx.expand(B, 1, H, W)], 1)   # where each pixel is
        films = self.film(self.text(words, word_mask)).split([2 * c for c in self.widths], dim=1)

        def modulate(h, k):
            gamma, beta = films[k].chunk(2, dim=1)
            return h * (1 + gamma[..., None, None]) + beta[..., None, None]

        full = modulate(self.stem(x), 0)
        half = modulate(self.down[0](full), 1)
        quarter = modulate(self.down[1](half), 2)
        half = modulate(self.up(torch.cat([F.interpolate(quarter, scale_factor=2, mode="nearest"), half], 1)), 3)
        return self.head(torch.cat([F.interpolate(half, scale_factor=2, mode="nearest"), full], 1))


def pixel_of(camera: Camera, point) -> int:
    """The flat pixel index (row * W + column) that a world point appears in."""
    col, row = camera.project(point)
    row, col = min(max(int(row), 0), camera.height - 1), min(max(int(col), 0), camera.width - 1)
    return row * camera.width + col


def skill_labels(env: str, states: np.ndarray) -> np.ndarray:
    """(N, 2) pick and place pixels of N demonstrations (N, T, 7), -1 where the suction never switched on: the
    cup's tip where it switched on (the object's top), and the surface the object was let go above (the tip
    where it switched off, lowered by the object's height, the pick's, and the release margin)."""
    labels = np.full((len(states), 2), -1)
    with kinematics(env) as world:
        for n, trajectory in enumerate(states):
            on = np.flatnonzero(trajectory[:, N_JOINTS] > 0.5)
            if len(on) == 0:
                continue
            released = min(on[-1] + 1, len(trajectory) - 1)      # the first state with the suction off again
            pick, release = (world.robot.fk_tip(trajectory[i, :N_JOINTS]) for i in (on[0], released))
            surface = release - np.array([0.0, 0.0, max(pick[2], 0.0) + PLACE_MARGIN])
            labels[n] = [pixel_of(world.camera, pick), pixel_of(world.camera, surface)]
    return labels


def pick_and_place(pick: np.ndarray, surface: np.ndarray, carry_z: float) -> list[Waypoint]:
    """The oracle's six waypoints between a perceived pick point (the object's top) and the surface to set it on."""
    height = max(float(pick[2]), 0.0)      # the object's height, as it stands on the table or a box floor
    place_z = surface[2] + height + PLACE_MARGIN
    return [Waypoint((pick[0], pick[1], carry_z), False), Waypoint((pick[0], pick[1], pick[2] + 0.002), True),
            Waypoint((pick[0], pick[1], carry_z), True), Waypoint((surface[0], surface[1], carry_z), True),
            Waypoint((surface[0], surface[1], place_z), False), Waypoint((surface[0], surface[1], carry_z), False)]


def train_saycan(cfg: SayCanConfig, lm: TextEncoder, minutes: float | None = None, workers: int = 1,
                 cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume, or load) the skill: cross-entropy over pixels for the pick and the place heatmap, on the
    first frame of each of the train tasks' demonstrations (CLIPort's objective)."""
    if cfg.env not in DOMAINS:
        raise ValueError(f"SayCan runs on {', '.join(DOMAINS)} (the paper's pick-and-place domains), not {cfg.env!r}")
    torch.manual_seed(cfg.seed)
    model = AffordanceNet(cfg, lm.cfg.dim)

    def make_loss(_):
        data = load_dataset(cfg.env, cfg.train_tasks, cfg.seed, workers, cache=cache)
        labels = skill_labels(cfg.env, data.states)
        keep = np.flatnonzero((labels >= 0).all(1))
        frames = torch.from_numpy(np.ascontiguousarray(data.frames[keep, 0]))
        words, mask = SubgoalTokens(lm)([data.subgoals[i] for i in keep])
        targets = torch.from_numpy(labels[keep])

        def loss_fn(net, rng):
            idx = torch.from_numpy(rng.integers(0, len(keep), cfg.batch_size))
            logits = net(frames[idx], words[idx], mask[idx]).flatten(2)      # (B, 2, H*W)
            return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), targets[idx].reshape(-1))   # pick, place
        return loss_fn

    identity = recipe.identity(cfg, model, lm)
    return train_resumable("saycan", identity, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr, cfg.weight_decay,
                           cfg.seed, minutes, cache, warm_start=MODEL.warm_start(identity, cfg.env))


class SayCanSkill:
    """The trained network with its text encoder: affordances of candidate subgoals and their pick / place pixels."""

    def __init__(self, net: AffordanceNet, lm: TextEncoder):
        self.net, self.tokens = net.eval(), SubgoalTokens(lm)

    @torch.no_grad()
    def heatmaps(self, frame: np.ndarray, subgoals: list[str]) -> torch.Tensor:
        """(len(subgoals), 2, H*W) pick and place logits of each subgoal on one frame."""
        images = torch.from_numpy(np.ascontiguousarray(frame))[None].expand(len(subgoals), -1, -1, -1)
        return self.net(images, *self.tokens(subgoals)).flatten(2)

    def affordances(self, logits: torch.Tensor) -> np.ndarray:
        """Each subgoal's affordance: its best pick logit plus its best place logit (unnormalised)."""
        return logits.max(-1).values.sum(-1).numpy()


MODEL = TrainedModel("saycan", "saycan-{env}", config=saycan_config, build=lambda cfg, lm: AffordanceNet(cfg, lm.cfg.dim),
                     identity=recipe.identity, train=train_saycan)


load_skill = recipe.policy_loader(MODEL, SayCanSkill)   # (env, scale) -> the skill a planner runs
