"""Rollout videos: the policy's mean action, a large render of the scene beside the agent's own input.

One frame per agent step (the reset frame included), laid out as

    [ camera view(s), `size` × `size` each ] [ agent input: the 64×64 act_view, upscaled ]
    [ task, method, checkpoint step                                                      ]
    [ episode, step                                                                      ]
    [ this step's reward (summed over the action repeat), the running return             ]

The agent input is exactly what `objective.act_view` hands the encoder: the centre crop of the
stored image (for UR5-reach the blend of its two views), drawn nearest-neighbour so its pixels show.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import dm_env
import numpy as np
import torch

from dreaming_cli.agent.agent import Agent
from dreaming_cli.training.episode import agent_policy, run_episode
from dreaming_cli.video import font, frames

CAPTION_TEMPLATE = ("EPISODE 99/99  STEP 9999/9999", "REWARD -9.999  RETURN -9999.9")
"""The longest caption a frame is sized for, so that every frame of a video has one shape."""


@dataclass(frozen=True)
class Layout:
    """What a rollout frame shows: the panel side, the camera labels, and the run's title."""

    size: int
    cameras: Sequence[int | str]
    title: str = ""

    def camera_labels(self) -> list[str]:
        if len(self.cameras) == 1:
            return ["SCENE"]
        return [f"CAMERA {camera}" for camera in self.cameras]

    @property
    def agent_label(self) -> str:
        return "AGENT INPUT (BLEND)" if len(self.cameras) > 1 else "AGENT INPUT 64X64"

    @property
    def width(self) -> int:
        """Width of the panel row: the camera views and the agent's input, GAP apart."""
        panels = len(self.cameras) + 1
        return panels * self.size + (panels - 1) * frames.GAP

    @property
    def label_scale(self) -> int:
        labels = [*self.camera_labels(), self.agent_label]
        return min(font.fit_scale(label, self.size - 2 * frames.PAD, largest=2) for label in labels)

    @property
    def caption_scale(self) -> int:
        lines = [*CAPTION_TEMPLATE, self.title]
        return min(font.fit_scale(line, self.width - 2 * frames.PAD, largest=2) for line in lines)


def agent_input(agent: Agent, image: np.ndarray) -> np.ndarray:
    """uint8 (H, W, 3) observation -> uint8 (S, S, 3): what the agent's encoder sees."""
    with torch.no_grad():
        view = agent.objective.act_view(torch.as_tensor(np.ascontiguousarray(image)))
    return frames.to_uint8(view)


def compose(layout: Layout, scene: np.ndarray, seen: np.ndarray, info: Sequence[str]) -> np.ndarray:
    """One frame from the scene render (S, S·n, 3), the agent's input (s, s, 3) and caption lines."""
    size, scale = layout.size, layout.label_scale
    views = [scene[:, i * size : (i + 1) * size] for i in range(len(layout.cameras))]
    panels = [frames.labelled(view, label, scale=scale)
              for view, label in zip(views, layout.camera_labels())]
    panels.append(frames.labelled(frames.upscale(seen, size), layout.agent_label, scale=scale))
    top = frames.hstack(panels)
    lines = [layout.title, *info] if layout.title else list(info)
    bar = frames.text_bar(top.shape[1], lines, scale=layout.caption_scale)
    return frames.pad(frames.vstack([top, bar]), frames.PAD)


def caption(episode: int, episodes: int, step: int, length: int | None, reward: float,
            total: float) -> tuple[str, str]:
    """(where in the run, what it earned): the two lines under every frame."""
    steps = f"{step}/{length}" if length else str(step)
    return f"EPISODE {episode + 1}/{episodes}  STEP {steps}", f"REWARD {reward:.3f}  RETURN {total:.1f}"


def record(
    env: dm_env.Environment, agent: Agent, layout: Layout, sink: Callable[[np.ndarray], None], *,
    episode: int = 0, episodes: int = 1, length: int | None = None,
) -> float:
    """Run one episode of the mean action, handing every composed frame to `sink`; its return."""
    policy = agent_policy(agent, explore=False)
    total = 0.0
    step = 0

    def show(time_step: dm_env.TimeStep) -> None:
        nonlocal total
        reward = float(time_step.reward or 0.0)
        total += reward
        seen = agent_input(agent, time_step.observation["image"])
        info = caption(episode, episodes, step, length, reward, total)
        sink(compose(layout, env.render(layout.size), seen, info))

    def act(time_step: dm_env.TimeStep, first: bool) -> np.ndarray:
        if first:
            show(time_step)  # the reset frame, before the first action
        return policy(time_step, first)

    def on_step(time_step: dm_env.TimeStep, action: np.ndarray) -> None:
        nonlocal step
        step += 1
        show(time_step)

    run_episode(env, act, on_step=on_step)
    return total
