"""Render the pictures of the custom tasks for docs/tasks.md.

    python -m dreaming_cli.tasks.render_docs docs/tasks

For every camera of every task: the 64x64 view the agent gets, the same upscaled x4 with
nearest-neighbour (so its pixels stay visible) and a 480x480 view. For UR5-reach also the blend,
the mean of its two 64x64 views, which is what the agent sees. Connector-insert is shown twice:
at the start, and with the plug aligned 1 mm above the rim, where the clearance is visible.
"""

from __future__ import annotations

import argparse
import pathlib

import imageio.v3 as iio
import numpy as np

from dreaming_cli.envs.gl import select_gl_backend

AGENT_SIZE = 64
LARGE_SIZE = 480
UPSCALE = 4
SEED = 3


def upscale(image: np.ndarray, factor: int = UPSCALE) -> np.ndarray:
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def blend(images) -> np.ndarray:
    """Pixel mean of same-sized uint8 views, as the env pipeline forms UR5-reach's observation."""
    return np.mean(np.stack(images).astype(np.float32), axis=0).round().astype(np.uint8)


def write_views(out: pathlib.Path, stem: str, physics, cameras) -> list[np.ndarray]:
    """Write the three pictures of each camera; return the 64x64 views."""
    small_views = []
    for camera in cameras:
        small = physics.render(AGENT_SIZE, AGENT_SIZE, camera_id=camera)
        iio.imwrite(out / f"{stem}_{camera}_64.png", small)
        iio.imwrite(out / f"{stem}_{camera}_64_x4.png", upscale(small))
        iio.imwrite(out / f"{stem}_{camera}_{LARGE_SIZE}.png",
                    physics.render(LARGE_SIZE, LARGE_SIZE, camera_id=camera))
        small_views.append(small)
    return small_views


def render_ur5_reach(out: pathlib.Path) -> None:
    from dreaming_cli.tasks import ur5_reach

    env = ur5_reach.make(random=SEED)
    env.reset()
    views = write_views(out, "ur5-reach", env.physics, ur5_reach.CAMERAS)
    iio.imwrite(out / "ur5-reach_blend_64.png", blend(views))
    iio.imwrite(out / "ur5-reach_blend_64_x4.png", upscale(blend(views)))


def render_connector_insert(out: pathlib.Path) -> None:
    from dreaming_cli.tasks import connector_insert

    env = connector_insert.make(random=SEED)
    env.reset()
    write_views(out, "connector-insert_start", env.physics, connector_insert.CAMERAS)
    physics = env.physics
    above = physics.hole()[:2].tolist() + [connector_insert.RIM_HEIGHT + 0.001]
    physics.named.data.qpos[["tool_x", "tool_y", "tool_z"]] = above
    physics.named.data.ctrl[["tool_x", "tool_y", "tool_z"]] = above
    physics.forward()
    write_views(out, "connector-insert_aligned", physics, connector_insert.CAMERAS)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=pathlib.Path, help="folder for the PNG files")
    out = parser.parse_args(argv).out
    out.mkdir(parents=True, exist_ok=True)
    select_gl_backend()  # before the tasks import dm_control, whose renderer fixes the backend
    render_ur5_reach(out)
    render_connector_insert(out)
    for path in sorted(out.glob("*.png")):
        print(path)


if __name__ == "__main__":
    main()
