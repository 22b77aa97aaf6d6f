"""`python -m spot_maniskill.replay -t out/run/video/trajectory.h5 [ManiSkill replay flags]`: ManiSkill's
trajectory replay tool with the SPOT environments registered (trajectory files store the bare env id)."""

from mani_skill.trajectory import replay_trajectory

import spot_maniskill  # noqa: F401  (registers the environments)

if __name__ == "__main__":
    replay_trajectory.main(replay_trajectory.parse_args())
