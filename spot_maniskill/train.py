"""CLI: ``python -m spot_maniskill.train {object-suggester,placement,mde} --env ENV --data DIR --out CKPT
--steps N --seed S [--resume] [--model dense|taxposed]``. Thin wrapper over `spot_maniskill.learning.train`."""

from __future__ import annotations

import sys

from spot_maniskill.learning.train import main

if __name__ == "__main__":
    sys.exit(main())
