"""SPOT's learned models in pure PyTorch (CPU-sized).

ops (FPS, kNN, ball query, Procrustes, canonical yaw frames) · pointnet2 · dgcnn · object_suggester ·
taxposed (TAXPose-D-lite) · dense_head (dense categorical placement head) · mde (deviation estimator
and its labels) · placement (shared placement input pipeline) · symmetry (per-class yaw handling) ·
data (on-disk formats, see DATA.md) · synthetic (toy demos) · demos / mde_demos (simulator data) ·
checkpoints · train · metrics · suggesters (adapters to planners/interfaces.py).
"""
