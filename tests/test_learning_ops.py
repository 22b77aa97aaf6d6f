"""Point-cloud ops of spot_maniskill.learning against brute force."""

import math

import numpy as np
import pytest
import torch

from spot_maniskill.learning import ops


def _brute_fps(x: np.ndarray, n: int, start: int) -> list[int]:
    idx = [start]
    d = np.full(len(x), np.inf)
    for _ in range(n - 1):
        d = np.minimum(d, ((x - x[idx[-1]]) ** 2).sum(-1))
        idx.append(int(np.argmax(d)))
    return idx


def test_fps_matches_brute_force_and_is_seeded():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3, 200, 3, generator=g, dtype=torch.float64)
    idx = ops.farthest_point_sample(x, 32, generator=torch.Generator().manual_seed(5))
    idx2 = ops.farthest_point_sample(x, 32, generator=torch.Generator().manual_seed(5))
    assert torch.equal(idx, idx2)
    for b in range(3):
        assert idx[b].tolist() == _brute_fps(x[b].numpy(), 32, int(idx[b, 0]))
    assert len(set(idx[0].tolist())) == 32


def test_fps_from_index_zero_matches_brute_force_in_float32():
    x = torch.rand(4, 300, 3, generator=torch.Generator().manual_seed(1))
    idx = ops.farthest_point_sample(x, 64, random_start=False)
    for b in range(4):
        assert idx[b].tolist() == _brute_fps(x[b].numpy(), 64, 0)


def test_knn_matches_brute_force():
    g = torch.Generator().manual_seed(1)
    q, r = torch.rand(2, 50, 3, generator=g), torch.rand(2, 120, 3, generator=g)
    d, idx = ops.knn(q, r, 7)
    for b in range(2):
        full = ((q[b, :, None] - r[b, None]) ** 2).sum(-1).numpy()
        ref = np.sort(full, axis=1)[:, :7]
        np.testing.assert_allclose(d[b].numpy(), ref, atol=1e-5)
        np.testing.assert_allclose(np.take_along_axis(full, idx[b].numpy(), 1), ref, atol=1e-5)


def test_ball_query_matches_brute_force():
    g = torch.Generator().manual_seed(2)
    q, r = torch.rand(1, 40, 3, generator=g), torch.rand(1, 300, 3, generator=g)
    radius, k = 0.15, 8
    idx = ops.ball_query(q, r, radius, k)[0].numpy()
    full = np.sqrt(((q[0, :, None] - r[0, None]) ** 2).sum(-1).numpy())
    for m in range(40):
        inside = np.flatnonzero(full[m] <= radius)
        got = set(idx[m].tolist())
        if len(inside) == 0:
            assert got == {int(np.argmin(full[m]))}
        elif len(inside) <= k:
            assert got == set(inside.tolist())
        else:
            nearest = set(np.argsort(full[m])[:k].tolist())
            assert got == nearest
        assert all(full[m, j] <= radius or len(inside) == 0 for j in idx[m])


def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    from spot_maniskill import se3

    return se3.quat_to_matrix(q)


def test_weighted_procrustes_recovers_rigid_transform():
    rng = np.random.default_rng(0)
    B, N = 4, 50
    src = rng.normal(size=(B, N, 3))
    R = np.stack([_random_rotation(rng) for _ in range(B)])
    t = rng.normal(size=(B, 3))
    dst = np.einsum("bij,bnj->bni", R, src) + t[:, None]
    w = rng.uniform(0.1, 1.0, (B, N))
    # outliers with zero weight must not matter
    dst[:, :5] += rng.normal(size=(B, 5, 3))
    w[:, :5] = 0.0
    Rp, tp = ops.weighted_procrustes(*(torch.tensor(a) for a in (src, dst, w)))
    np.testing.assert_allclose(Rp.numpy(), R, atol=1e-5)
    np.testing.assert_allclose(tp.numpy(), t, atol=1e-5)
    assert np.allclose(np.linalg.det(Rp.numpy()), 1.0)


def test_procrustes_reflection_fix():
    # a planar point set mirrored through its plane: the best proper rotation has det +1
    rng = np.random.default_rng(1)
    src = np.concatenate([rng.normal(size=(1, 30, 2)), np.zeros((1, 30, 1))], -1)
    dst = src.copy()
    dst[..., 0] *= -1  # a reflection
    R, _ = ops.weighted_procrustes(torch.tensor(src), torch.tensor(dst))
    assert np.linalg.det(R[0].numpy()) == pytest.approx(1.0, abs=1e-9)


def test_yaw_procrustes_recovers_yaw_transform():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(3, 40, 3))
    yaw = rng.uniform(-math.pi, math.pi, 3)
    R = ops.yaw_matrix(torch.tensor(yaw)).numpy()
    t = rng.normal(size=(3, 3))
    dst = np.einsum("bij,bnj->bni", R, src) + t[:, None]
    Rp, tp = ops.weighted_procrustes_yaw(torch.tensor(src), torch.tensor(dst))
    np.testing.assert_allclose(Rp.numpy(), R, atol=1e-6)
    np.testing.assert_allclose(tp.numpy(), t, atol=1e-6)


def test_canonical_frame_is_yaw_equivariant():
    rng = np.random.default_rng(3)
    x = torch.tensor(rng.normal(size=(2, 80, 3)) * [0.2, 0.05, 0.03] + [0.3, -0.1, 0.05])
    x[:, :10] += torch.tensor([0.2, 0.0, 0.0], dtype=torch.float64)  # skew so the sign is defined
    G = ops.to_transform(
        ops.yaw_matrix(torch.tensor([0.7, -2.0], dtype=torch.float64)),
        torch.tensor([[0.1, 0.2, 0.0], [-0.3, 0.0, 0.0]]).double(),
    )
    F1 = ops.canonical_frame(x)
    F2 = ops.canonical_frame(ops.apply_transform(G, x))
    np.testing.assert_allclose((F2 @ G).numpy(), F1.numpy(), atol=1e-8)


def test_symmetric_yaw_recovers_square_orientation_mod_90():
    rng = np.random.default_rng(4)
    from spot_maniskill.learning.synthetic import cube_points

    p = cube_points(300, rng)
    for yaw in (0.3, -1.2, 2.9):
        R = ops.yaw_matrix(torch.tensor(yaw)).numpy()
        q = torch.tensor((p @ R.T)[None, :, :2])
        p0 = torch.tensor(p[None, :, :2])
        d = float(ops.symmetric_yaw(q, 4) - ops.symmetric_yaw(p0, 4))
        err = (d - yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4
        assert abs(err) < 0.03
