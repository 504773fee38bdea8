import numpy as np
import pytest
import torch

from nets.models import rotations as R
from nets.engine.bvh import BVHError, load_motion, read_bvh
from nets.models.kinematics import forward_kinematics


@pytest.fixture(scope="module")
def clip(shared):
    return load_motion(shared / "mocap" / "cmu" / "02" / "02_01.bvh")


def test_reference_vectors(clip, shared):
    ref = np.load(shared / "vectors" / "cmu_02_01_motion.npz")
    assert len(clip.rotations) == int(ref["frames_at_30fps"])
    assert clip.pelvis_height == pytest.approx(float(ref["pelvis_height"]), rel=1e-6)
    n = len(ref["root"])
    assert np.abs(clip.root[:n] - ref["root"]).max() < 1e-4
    q, r = clip.rotations[:n], ref["rotations"]
    assert np.minimum(np.abs(q - r), np.abs(q + r)).max() < 1e-4   # up to the sign of each quaternion
    assert np.abs(clip.tpose_joints - ref["tpose_joints"]).max() < 1e-4


def test_frame_count_and_units(clip, shared):
    bvh = read_bvh(shared / "mocap" / "cmu" / "02" / "02_01.bvh")
    assert bvh.fps == 120.0 and bvh.motion.shape == (344, 96)
    # frame 0 dropped, every 4th of the remaining 343 frames: 86 at 30 fps
    assert clip.rotations.shape == (86, 22, 4) and clip.root.shape == (86, 3) and clip.fps == 30.0
    assert np.allclose(np.linalg.norm(clip.rotations, axis=-1), 1, atol=1e-5)


def test_first_frame_feet_on_floor_pelvis_at_scaled_height(clip, mid_body):
    h = mid_body.pelvis_height
    j, _ = forward_kinematics(torch.from_numpy(clip.rotations[:1]), torch.from_numpy(clip.root[:1] * h),
                              torch.from_numpy(mid_body.rest_joints))
    feet = j[0, [7, 8, 10, 11], 2]
    assert feet.min().abs() < 0.05   # the lowest foot joint within a few cm of the floor
    assert j[0, 0, 2] == pytest.approx(clip.root[0, 2] * h, abs=1e-6)
    assert 0.85 * h < j[0, 0, 2] < 1.15 * h


def test_walk_goes_forward(shared):
    m = load_motion(shared / "mocap" / "cmu" / "07" / "07_01.bvh")
    facing = R.apply(torch.from_numpy(m.rotations[:, 0]), torch.tensor([0.0, -1.0, 0.0]).expand(len(m.root), 3))
    step = m.root[-1] - m.root[0]
    step[2] = 0
    assert (facing.mean(0).numpy() @ (step / np.linalg.norm(step))) > 0.9


def test_bad_file(tmp_path):
    f = tmp_path / "bad.bvh"
    f.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n}\n"
                 "MOTION\nFrames: 2\nFrame Time: 0.01\n0 0 0\n")
    with pytest.raises(BVHError):
        read_bvh(f)
    with pytest.raises(BVHError):
        read_bvh(tmp_path / "missing.bvh")
