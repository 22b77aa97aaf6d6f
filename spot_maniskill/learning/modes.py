"""How the dense placement head turns its per-point distribution into k modes (`DenseHead.sample`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class ModeSampling:
    """How the dense head turns its per-point distribution into k modes (`DenseHead.sample`)."""

    min_segment_mass: float = 0.0
    """Every support with at least this share of the probability gets its own mode (0: off)."""
    radius_scale: float = 0.0
    """Suppression radius in units of the moved object's xy radius (0: the checkpoint's fixed radius)."""
    table_radius: float = 0.0
    """Least suppression radius (m) around a pick on the table (0: as on objects)."""

    def options(self) -> dict[str, float]:
        """Keyword arguments of `DenseHead.sample`; none for the defaults, so any model's call stays plain."""
        return asdict(self) if self != ModeSampling() else {}
