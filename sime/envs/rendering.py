"""Offscreen rendering settings shared by the task suites."""

from __future__ import annotations

from typing import Any


def fast_offscreen(model: Any, scene: Any = None) -> None:
    """No multisampling (on ``model``, before its offscreen buffer is made), and no shadows or
    reflections (on ``scene``): about 4x faster frames on a CPU renderer (llvmpipe), at 84 px
    hardly visible."""
    import mujoco

    model.vis.quality.offsamples = 0
    if scene is not None:
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
