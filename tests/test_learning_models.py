"""Learned models: equivariance, diversity rescoring, tiny training, checkpoints, planner adapters."""

import math

import numpy as np
import pytest
import torch

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.learning.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from spot_maniskill.learning.dense_head import DenseHead, DenseHeadConfig
from spot_maniskill.learning.dgcnn import DGCNNConfig
from spot_maniskill.learning.mde import MDE, MDEConfig, deviation_label
from spot_maniskill.learning.object_suggester import ObjectSuggester, ObjectSuggesterConfig
from spot_maniskill.learning.placement import build_batch, transitions_to_items
from spot_maniskill.learning.pointnet2 import PointNet2Config
from spot_maniskill.learning.suggesters import (
    LearnedDeviationEstimator,
    LearnedObjectSuggester,
    LearnedPlacementSuggester,
    snap_yaw,
)
from spot_maniskill.learning.synthetic import make_deviation_sample, make_transition
from spot_maniskill.learning.taxposed import TAXPoseD, TAXPoseDConfig, select_latents
from spot_maniskill.planners import interfaces

torch.set_num_threads(2)
torch.set_flush_denormal(True)  # subnormals make tiny CPU trainings ~40x slower
SMALL = DGCNNConfig(in_dim=4, widths=(16, 16, 32, 32), emb_dims=32, k=8)


def small_taxposed():
    torch.manual_seed(0)
    cfg = TAXPoseDConfig(
        n_action=32,
        n_anchor=96,
        decoder=SMALL,
        prior=DGCNNConfig(in_dim=3, widths=(16, 16, 16, 16), emb_dims=32, k=8),
        posterior=DGCNNConfig(in_dim=4, widths=(16, 16, 16, 16), emb_dims=32, k=8),
        ff=64,
    )
    return TAXPoseD(cfg)


def small_dense():
    torch.manual_seed(0)
    return DenseHead(DenseHeadConfig(n_action=32, n_anchor=128, encoder=SMALL, action_dims=32))


def small_pn2(in_dim):
    return PointNet2Config(
        in_dim=in_dim, nsample=16, mlp1=(16, 16, 32), mlp2=(32, 32, 64), mlp_global=(64,), out_dim=64
    )


def _yaw_motion(yaw, xy):
    return se3.yaw_about(np.zeros(3), yaw, [xy[0], xy[1], 0.0])


def _moved(cloud: SegmentedCloud, G: np.ndarray) -> SegmentedCloud:
    return SegmentedCloud(se3.apply(G, cloud.points), cloud.object_ids, cloud.classes)


@pytest.mark.parametrize("make", [small_taxposed, small_dense])
def test_placement_output_moves_with_the_scene(make):
    """Yaw + planar translation of the whole scene moves every suggestion with it: T' = G T G^-1."""
    model = make().eval()
    sugg = LearnedPlacementSuggester(model, yaw_snap=False, support_snap=False)
    t = make_transition("SynthStacking", 3)
    G = _yaw_motion(1.1, [0.3, -0.2])
    ((T1, p1),) = sugg.suggest(t.before, [t.moved_id], 5, np.random.default_rng(7))
    ((T2, p2),) = sugg.suggest(_moved(t.before, G), [t.moved_id], 5, np.random.default_rng(7))
    expect = G @ T1 @ se3.invert(G)
    np.testing.assert_allclose(T2, expect, atol=2e-4)
    np.testing.assert_allclose(p1, p2, atol=1e-5)
    assert T1.shape == (5, 4, 4) and p1.shape == (5,) and abs(p1.sum() - 1) < 1e-6


def test_point_encoders_agree_with_their_edge_by_edge_definitions():
    """The shortcuts of the inference path give the same numbers as the plain definitions: PointNet++
    on one cloud broadcast over the batch (its centres found once) as on a materialised copy; the dense
    head's wide-context max as max_j leaky(W_f f_j + W_x (x_j - x_i)); DGCNN as a max over the k axis
    last."""
    from spot_maniskill.learning.dgcnn import DGCNN
    from spot_maniskill.learning.ops import gather, knn
    from spot_maniskill.learning.pointnet2 import PointNet2

    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    pn2 = PointNet2(small_pn2(3)).eval()
    xyz = torch.rand(1, 200, 3, generator=g).expand(5, -1, -1)
    feat = torch.rand(5, 200, 3, generator=g)
    with torch.no_grad():
        assert torch.allclose(pn2(xyz, feat), pn2(xyz.contiguous(), feat), atol=1e-6)

    head = small_dense().eval()
    f_all, scene = torch.rand(2, 160, 32, generator=g), torch.rand(2, 160, 3, generator=g)
    b = scene[:, 32:]
    _, idx = knn(b, scene, head.cfg.context_k)
    with torch.no_grad():
        edge = gather(head.context_f(f_all), idx) + head.context_x(gather(scene, idx) - b.unsqueeze(2))
        plain = torch.nn.functional.leaky_relu(edge, 0.2).max(2).values
        assert torch.allclose(head._wide_edge_max(f_all, scene, b, idx), plain, atol=1e-5)

    dg = DGCNN(SMALL).eval()
    x = torch.rand(2, 100, 4, generator=g)
    with torch.no_grad():
        _, nn_idx = knn(x[..., :3], x[..., :3], SMALL.k)
        nb = gather(x, nn_idx)
        e = torch.cat([nb - x.unsqueeze(2), x.unsqueeze(2).expand_as(nb)], -1).permute(0, 3, 1, 2)
        pooled = []
        for layer in dg.layers:
            e = layer(e)
            pooled.append(e.max(-1).values)
        plain = dg.proj(torch.cat(pooled, 1)).transpose(1, 2)
        assert torch.allclose(dg(x), plain, atol=1e-5)


def test_rescoring_suppresses_nearby_points_even_with_negative_logits():
    # two clusters of points; all logits negative; cluster A slightly preferred
    pts = torch.cat([torch.zeros(20, 3) + torch.linspace(0, 0.01, 20)[:, None], torch.ones(20, 3)])[None]
    logits = torch.cat([torch.full((20,), -1.0), torch.full((20,), -1.2)])[None]
    idx_log, mass = select_latents(logits, pts, 2, "log", 1e-4, 0.05)
    idx_nms, _ = select_latents(logits, pts, 2, "nms", 1e-4, 0.05)
    idx_top, _ = select_latents(logits, pts, 2, "topk", 1e-4, 0.05)
    for idx in (idx_log, idx_nms):
        assert (idx[0, 0] < 20) and (idx[0, 1] >= 20), "second pick must come from the other cluster"
    assert (idx_top[0] < 20).all()  # plain top-k stays in one mode
    assert mass[0, 0] == pytest.approx(
        20 * math.exp(-1) / (20 * math.exp(-1) + 20 * math.exp(-1.2)), rel=1e-4
    )


def test_tiny_dense_training_lowers_loss_and_beats_chance():
    model = small_dense()
    opt = torch.optim.AdamW(model.parameters(), 3e-3)
    ts = [make_transition("SynthStacking", s) for s in range(16)]
    rng, gen = np.random.default_rng(0), torch.Generator().manual_seed(0)
    items = transitions_to_items(ts)
    evalb = build_batch(items, 32, 128, np.random.default_rng(1), torch.Generator().manual_seed(1))

    def near_goal_mass():
        with torch.no_grad():
            logits, _, _ = model(evalb)
        prob = torch.softmax(logits, -1)
        near = torch.stack(
            [
                (
                    torch.cdist(
                        evalb.anchor[i], torch.as_tensor(evalb.goal_candidates[i], dtype=torch.float32)
                    )
                    .min(1)
                    .values
                    < 0.045
                )
                for i in range(len(ts))
            ]
        ).float()
        return float((prob * near).sum(-1).mean()), float(near.mean())

    before, chance = near_goal_mass()
    losses = []
    for step in range(60):
        b = build_batch([items[(step * 4 + j) % 16] for j in range(4)], 32, 128, rng, gen, augment=True)
        loss, _ = model.loss(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    after, _ = near_goal_mass()
    assert np.mean(losses[-10:]) < np.mean(losses[:10])
    assert after > 2 * chance and after > before


def test_tiny_taxposed_training_lowers_loss():
    model = small_taxposed()
    opt = torch.optim.AdamW(model.parameters(), 2e-3)
    ts = [make_transition("SynthStacking", s) for s in range(4)]
    b = build_batch(
        transitions_to_items(ts),
        32,
        96,
        np.random.default_rng(0),
        torch.Generator().manual_seed(0),
        augment=True,
    )
    gen = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(25):
        loss, stats = model.loss(b, gen)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        losses.append(float(loss))
    assert np.isfinite(losses).all()
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])
    out = model.sample(b, 4)
    assert out["T"].shape == (4, 4, 4, 4) and torch.allclose(out["prob"].sum(-1), torch.ones(4))


def test_checkpoint_round_trip_and_errors(tmp_path):
    model = small_dense().eval()
    path = save_checkpoint(
        tmp_path / "SynthStacking" / "dense_head.pt", model, {"command": "x", "steps": 3, "metrics": {"a": 1}}
    )
    loaded, manifest = load_checkpoint(path, "dense_head")
    assert manifest["steps"] == 3 and manifest["model_config"]["n_anchor"] == 128
    b = build_batch(
        transitions_to_items([make_transition("SynthStacking", 1)]),
        32,
        128,
        np.random.default_rng(0),
        torch.Generator().manual_seed(0),
    )
    with torch.no_grad():
        assert torch.allclose(model(b)[0], loaded(b)[0])
    assert (tmp_path / "SynthStacking" / "dense_head.manifest.json").is_file()

    with pytest.raises(
        CheckpointError,
        match=r"python -m spot_maniskill\.train placement --model dense --env SpotBlockStacking-v1",
    ):
        load_checkpoint(tmp_path / "missing.pt", "dense_head", "SpotBlockStacking-v1")
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"corrupt.*python -m spot_maniskill\.train mde"):
        load_checkpoint(bad, "mde", "SpotBlockStacking-v1")
    with pytest.raises(CheckpointError, match="object-suggester"):
        load_checkpoint(path, "object_suggester")  # wrong kind


def test_adapters_conform_to_planner_interfaces():
    torch.manual_seed(0)
    t = make_transition("SynthStacking", 5)
    obj = LearnedObjectSuggester(
        ObjectSuggester(ObjectSuggesterConfig(n_points=256, encoder=small_pn2(1), hidden=(32,)))
    )
    pl = LearnedPlacementSuggester(small_dense().eval())
    mde = LearnedDeviationEstimator(MDE(MDEConfig(n_points=256, encoder=small_pn2(3), hidden=(32,))))
    assert isinstance(obj, interfaces.ObjectSuggester)
    assert isinstance(pl, interfaces.PlacementSuggester)
    assert isinstance(mde, interfaces.DeviationEstimator)
    p = obj.object_probabilities(t.before)
    assert sorted(p) == t.before.movable_ids and abs(sum(p.values()) - 1) < 1e-9
    out = pl.suggest(t.before, [0, 2], 4, np.random.default_rng(0))
    assert len(out) == 2 and out[0][0].shape == (4, 4, 4) and out[1][1].shape == (4,)
    acts = [(i, T) for T in out[0][0] for i in (0,)] + [(2, out[1][0][0])]
    d = mde.deviations(t.before, acts)
    assert d.shape == (5,) and np.isfinite(d).all()


def test_yaw_snap_aligns_cube_with_its_support():
    t = make_transition("SynthStacking", 11)
    cloud, oid = t.before, t.moved_id
    T = t.transform.copy()
    c_goal = se3.apply(T, cloud.object_points(oid).astype(np.float64).mean(0)[None])[0]
    Tbad = se3.yaw_about(c_goal, 0.5) @ T  # 28.6 deg off the demo's (support-aligned) yaw
    Ts = snap_yaw(Tbad, cloud, oid, 4)
    err = (se3.yaw_of(Ts @ se3.invert(T)) + math.pi / 4) % (math.pi / 2) - math.pi / 4
    assert abs(err) < math.radians(6)
    np.testing.assert_allclose(
        se3.apply(Ts, c_goal[None] * 0 + cloud.object_points(oid).mean(0))[0], c_goal, atol=1e-6
    )


def test_mde_label_orders_good_and_bad_executions():
    s = make_deviation_sample("SynthStacking", 0)
    pred = s.predicted
    n_obj = len(s.start.movable_ids)
    # perfect execution: unmoved objects give 1 each, the moved one eps / (CD(pred, start) + eps) < 1
    good = deviation_label(pred, pred, s.start, eps=1e-4)
    assert n_obj - 1 < good < n_obj
    # synthetic samples whose cube fell off score higher than those that stayed where predicted
    stable, fell = [], []
    for seed in range(16):
        d = make_deviation_sample("SynthStacking", seed)
        miss = np.linalg.norm(
            d.predicted.object_points(d.moved_id).mean(0) - d.executed.object_points(d.moved_id).mean(0)
        )
        (fell if miss > 0.02 else stable).append(d.deviation)
    assert stable and fell and min(fell) > max(stable)


def test_loading_wraps_a_placement_checkpoint_in_the_suggester(tmp_path):
    from spot_maniskill.learning.loading import load_placement_suggester

    path = save_checkpoint(
        tmp_path / "SynthStacking" / "dense_head.pt", small_dense(), {"steps": 1, "env": "SynthStacking"}
    )
    sugg = load_placement_suggester("SynthStacking", checkpoint_dir=tmp_path)
    assert isinstance(sugg, LearnedPlacementSuggester)
    assert path.is_file()


def test_dense_head_gives_each_heavy_segment_its_own_mode(monkeypatch):
    """A wide table spreads its mass thinly; a small host with 10 % of the mass still gets a pick."""
    from spot_maniskill.learning.placement import PlacementBatch

    model = small_dense().eval()
    g = torch.Generator().manual_seed(0)
    table = torch.cat([torch.rand(300, 2, generator=g) * 0.6 - 0.3, torch.zeros(300, 1)], 1)
    host = torch.tensor([0.5, 0.5, 0.05]) + 0.01 * torch.rand(50, 3, generator=g)
    crumb = torch.tensor([-0.5, 0.5, 0.05]) + 0.01 * torch.rand(4, 3, generator=g)
    anchor = torch.cat([table, host, crumb])[None]
    ids = torch.cat([torch.full((300,), -1), torch.full((50,), 1), torch.full((4,), 2)])[None]
    prob = torch.cat(
        [torch.full((300,), 0.895 / 300), torch.full((50,), 0.1 / 50), torch.full((4,), 0.005 / 4)]
    )
    logits = prob.log()[None]
    N = anchor.shape[1]
    out = (logits, torch.zeros(1, N, 3), torch.zeros(1, N, model.cfg.yaw_bins))
    monkeypatch.setattr(model, "forward", lambda batch: out)
    batch = PlacementBatch(
        action=torch.zeros(1, 8, 3),
        anchor=anchor,
        anchor_is_object=ids >= 0,
        frame=torch.eye(4)[None],
        order=torch.tensor([0]),
        anchor_ids=ids,
    )
    plain = ids[0, model.sample(batch, 3)["anchor_index"][0]]
    assert (plain == -1).all()  # every pick on the table
    res = model.sample(batch, 3, min_segment_mass=0.05)
    seg = ids[0, res["anchor_index"][0]]
    assert seg[0] == -1 and seg[1] == 1  # heaviest segment first, then the host
    assert 2 not in seg.tolist()  # the 0.5 % crumb gets no mode of its own
    assert int(res["prob"][0].argmax()) == 1  # all of the host's mass lies in one mode, the table's is spread
    assert abs(float(res["prob"][0].sum()) - 1) < 1e-6


def test_dense_head_suppresses_modes_within_the_moved_objects_radius(monkeypatch):
    """With ``radius_scale`` the k table picks of a 20 cm wide object lie at least its radius apart."""
    from spot_maniskill.learning.placement import PlacementBatch

    model = small_dense().eval()
    g = torch.Generator().manual_seed(1)
    table = torch.cat([torch.rand(400, 2, generator=g) * 0.6 - 0.3, torch.zeros(400, 1)], 1)[None]
    peak = -((table[0, :, :2] - torch.tensor([0.1, 0.0])) ** 2).sum(-1) / 0.01  # one smooth peak
    N = table.shape[1]
    out = (peak[None], torch.zeros(1, N, 3), torch.zeros(1, N, model.cfg.yaw_bins))
    monkeypatch.setattr(model, "forward", lambda batch: out)
    a = torch.linspace(0, 2 * math.pi, 32)
    action = torch.stack([0.1 * torch.cos(a), 0.1 * torch.sin(a), torch.zeros(32)], -1)[None]  # radius 10 cm
    batch = PlacementBatch(
        action, table, torch.zeros(1, N, dtype=torch.bool), torch.eye(4)[None], torch.tensor([0])
    )

    def min_gap(res):
        c = table[0, res["anchor_index"][0], :2]
        d = (c[:, None] - c[None]).norm(dim=-1) + torch.eye(len(c)) * 9
        return float(d.min())

    assert min_gap(model.sample(batch, 4)) < 0.1  # the fixed 3 cm radius bunches them on the peak
    assert min_gap(model.sample(batch, 4, radius_scale=1.0)) >= 0.1 - 1e-6


def test_dense_head_table_radius_spreads_table_picks_only(monkeypatch):
    """``table_radius`` keeps table picks that far apart; picks on an object keep the trained 3 cm."""
    from spot_maniskill.learning.placement import PlacementBatch

    model = small_dense().eval()
    g = torch.Generator().manual_seed(2)
    table = torch.cat([torch.rand(400, 2, generator=g) * 0.6 - 0.3, torch.zeros(400, 1)], 1)
    top = torch.cat([torch.rand(60, 2, generator=g) * 0.05 + 0.2, torch.full((60, 1), 0.05)], 1)  # a 5 cm top
    anchor = torch.cat([table, top])[None]
    ids = torch.cat([torch.full((400,), -1), torch.full((60,), 1)])[None]
    xy = anchor[0, :, :2]
    peaks = -((xy - torch.tensor([0.0, 0.0])) ** 2).sum(-1) / 0.01 - 2.0 * (ids[0] == -1)
    peaks = torch.maximum(
        peaks, -((xy - torch.tensor([0.225, 0.225])) ** 2).sum(-1) / 0.001
    )  # the top heaviest
    N = anchor.shape[1]
    out = (peaks[None], torch.zeros(1, N, 3), torch.zeros(1, N, model.cfg.yaw_bins))
    monkeypatch.setattr(model, "forward", lambda batch: out)
    batch = PlacementBatch(torch.zeros(1, 8, 3), anchor, ids >= 0, torch.eye(4)[None], torch.tensor([0]), ids)

    def gaps(res, on):
        picks = res["anchor_index"][0]
        c = xy[picks[ids[0, picks] == on]]
        d = (c[:, None] - c[None]).norm(dim=-1) + torch.eye(len(c)) * 9
        return len(c), float(d.min()) if len(c) > 1 else 9.0

    n_top, gap_top = gaps(model.sample(batch, 8), 1)
    assert n_top >= 2 and gap_top >= model.cfg.nms_radius - 1e-6  # the top still gets several 3 cm picks
    assert gaps(model.sample(batch, 8), -1)[1] < 0.08  # the fixed radius bunches table picks
    spread = model.sample(batch, 8, table_radius=0.08)
    assert gaps(spread, 1) == (n_top, gap_top)
    assert gaps(spread, -1)[1] >= 0.08 - 1e-6


def test_pipeline_selects_either_placement_model_and_names_a_missing_one(tmp_path):
    from spot_maniskill.learning.checkpoints import MissingCheckpointError
    from spot_maniskill.pipeline import build_planner
    from spot_maniskill.scene import Scene
    from spot_maniskill.suites import SCENES_DIR

    scene = Scene.load(SCENES_DIR / "block_stacking/len2/000.json")
    env_dir = tmp_path / scene.env_id
    save_checkpoint(env_dir / "dense_head.pt", small_dense(), {"steps": 1, "env": scene.env_id})

    def placement_model(choice):
        planner = build_planner(
            scene.env_id, scene.goal, "spot", choice, "uniform", "none", checkpoint_dir=tmp_path
        )
        return type(planner.placement.model)

    assert placement_model("learned") is DenseHead and placement_model("dense") is DenseHead
    with pytest.raises(MissingCheckpointError, match="placement --model taxposed .*taxposed.pt"):
        placement_model("taxposed")
    save_checkpoint(env_dir / "taxposed.pt", small_taxposed(), {"steps": 1, "env": scene.env_id})
    assert placement_model("taxposed") is TAXPoseD and placement_model("learned") is DenseHead


def test_per_object_labels_do_not_grow_with_the_object_count():
    """The summed label of a perfect move is about the object count; averaged, it is about 1 for any
    count, and on a fixed count averaging is the sum up to a factor (the same clipped, scaled labels)."""
    from dataclasses import replace

    from spot_maniskill.learning.mde import MDELabels

    s = make_deviation_sample("SynthStacking", 0)
    n = len(s.start.movable_ids)
    labels = MDELabels(eps=1.0, clip_max=3.2, objects=3)
    mean = labels.per_object()
    assert mean.clip_max == pytest.approx(3.2 / 3) and mean.reduction == "mean"
    assert labels.reduce(s) is s
    assert mean.reduce(s).deviation == pytest.approx(s.deviation / n)
    perfect = replace(s, deviation=deviation_label(s.predicted, s.predicted, s.start, eps=1.0))
    assert perfect.deviation == pytest.approx(n, abs=0.1)
    assert mean.reduce(perfect).deviation == pytest.approx(1.0, abs=0.1 / n)
    with pytest.raises(ValueError, match="objects"):
        MDELabels(eps=1.0).per_object()
