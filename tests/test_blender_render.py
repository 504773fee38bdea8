"""The Workbench picture helper, through the bpy module in a separate process
with an isolated Blender user folder."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_render_scene_file(tmp_path):
    pytest.importorskip("bpy")
    from nets.evaluation.demo import write_scene
    from nets.core.skeleton import PARENTS
    joints = np.zeros((22, 3), np.float32)
    joints[:, 2] = np.linspace(0, 1.5, 22)
    scene = write_scene(tmp_path / "t.scene.npz", points=[(np.random.default_rng(0).random((200, 3)), (0, 0, 1), 0.01)],
                        skeletons=[(joints, PARENTS, (1, 0, 0))], resolution=(400, 300))
    env = {**os.environ, "BLENDER_USER_CONFIG": str(tmp_path / "cfg"), "BLENDER_USER_SCRIPTS": str(tmp_path / "scripts"),
           "BLENDER_USER_RESOURCES": str(tmp_path / "res")}
    code = textwrap.dedent(f"""
        from dev.render import render_scene_file
        render_scene_file({str(scene)!r})
    """)
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True, capture_output=True, timeout=300)
    png = tmp_path / "t.png"
    from PIL import Image
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape == (300, 400, 3)
    blue = (img[..., 2] > img[..., 0] + 40).sum()
    red = (img[..., 0] > img[..., 2] + 40).sum()
    assert blue > 20 and red > 20   # both the points and the skeleton are drawn
