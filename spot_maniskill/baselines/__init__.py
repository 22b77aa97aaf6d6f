"""Baselines SPOT is compared with: end-to-end policies trained on expert demonstrations."""
