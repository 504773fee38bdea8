import math

import pytest
import torch

from nets.models import rotations as R


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_matrix_round_trip(dtype):
    g = torch.Generator().manual_seed(0)
    q = R.canonical(R.normalize(torch.randn(100, 4, generator=g, dtype=dtype)))
    back = R.from_matrix(R.to_matrix(q))
    tol = 1e-5 if dtype == torch.float32 else 1e-10
    assert torch.allclose(back, q, atol=tol)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_apply_matches_matrix_and_product(dtype):
    g = torch.Generator().manual_seed(1)
    a = R.normalize(torch.randn(50, 4, generator=g, dtype=dtype))
    b = R.normalize(torch.randn(50, 4, generator=g, dtype=dtype))
    v = torch.randn(50, 3, generator=g, dtype=dtype)
    tol = 1e-5 if dtype == torch.float32 else 1e-10
    assert torch.allclose(R.apply(a, v), (R.to_matrix(a) @ v[..., None])[..., 0], atol=tol)
    # (a * b) v == a (b v): b first
    assert torch.allclose(R.apply(R.multiply(a, b), v), R.apply(a, R.apply(b, v)), atol=tol)
    assert torch.allclose(R.apply(R.conjugate(a), R.apply(a, v)), v, atol=tol)


def test_hand_checked_quarter_turn():
    q = R.from_axis_angle(torch.tensor([0.0, 0.0, 1.0]), torch.tensor(math.pi / 2))
    assert torch.allclose(q, torch.tensor([math.sqrt(0.5), 0, 0, math.sqrt(0.5)]), atol=1e-7)  # wxyz
    assert torch.allclose(R.apply(q, torch.tensor([1.0, 0, 0])), torch.tensor([0.0, 1, 0]), atol=1e-6)


def test_euler_zyx_is_rz_ry_rx():
    q = R.from_euler(torch.tensor([90.0, 0.0, 0.0], dtype=torch.float64), "ZYX")
    assert torch.allclose(R.apply(q, torch.tensor([1.0, 0, 0], dtype=torch.float64)),
                          torch.tensor([0.0, 1, 0], dtype=torch.float64), atol=1e-12)
    # X applied first: Rz(90) Rx(90) takes y to z, then z stays z
    q = R.from_euler(torch.tensor([90.0, 0.0, 90.0], dtype=torch.float64), "ZYX")
    assert torch.allclose(R.apply(q, torch.tensor([0.0, 1, 0], dtype=torch.float64)),
                          torch.tensor([0.0, 0, 1], dtype=torch.float64), atol=1e-12)


def test_between_is_smallest_and_handles_antiparallel():
    u = torch.tensor([[1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0]], dtype=torch.float64)
    v = torch.tensor([[0, 1.0, 0], [0, 0, 1.0], [-1.0, 0, 0]], dtype=torch.float64)
    q = R.between(u, v)
    assert torch.allclose(R.apply(q, u), v, atol=1e-12)
    assert torch.allclose(R.angle_between(q[0], R.identity(dtype=torch.float64)), torch.tensor(math.pi / 2, dtype=torch.float64))
    assert torch.allclose(q[1], R.identity(dtype=torch.float64))


def test_bad_shape_raises():
    with pytest.raises(ValueError):
        R.multiply(torch.zeros(3), torch.zeros(4))


def test_gradcheck_apply():
    q = R.normalize(torch.randn(4, 4, dtype=torch.float64)).requires_grad_()
    v = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(R.apply, (q, v))


def test_multiply_equals_roma():
    import roma
    g = torch.Generator().manual_seed(5)
    a = R.normalize(torch.randn(30, 4, generator=g, dtype=torch.float64))
    b = R.normalize(torch.randn(30, 4, generator=g, dtype=torch.float64))
    ref = R.xyzw_to_wxyz(roma.quat_product(R.wxyz_to_xyzw(a), R.wxyz_to_xyzw(b)))
    assert torch.allclose(R.multiply(a, b), ref, atol=1e-12)


def test_numpy_continuous_signs_hand_checked():
    """quat.continuous: each quaternion on the side of the one before (and of ``prev`` before the first), joint
    by joint; the input is left as it was."""
    import numpy as np
    from nets.core import quat
    a, b = np.array([1.0, 0, 0, 0]), np.array([0.6, 0.8, 0, 0])
    q = np.stack([np.stack([a, b]), np.stack([-a, b]), np.stack([-a, -b])])     # (3 frames, 2 joints, 4)
    out = quat.continuous(q)
    assert np.array_equal(out, np.stack([np.stack([a, b])] * 3))
    assert np.array_equal(q[1, 0], -a)                                            # a copy
    assert np.array_equal(quat.continuous(q, prev=np.stack([-a, -b])), -out)     # the side of prev
