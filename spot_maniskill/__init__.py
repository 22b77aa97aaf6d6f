"""spot-maniskill: SPOT (Search over Point cloud Object Transformations) for ManiSkill3.

Importing the package registers the environments (`SpotBlockStacking-v1`, `SpotConstrainedPacking-v1`,
`SpotTableBussing-v1`) with ManiSkill and gymnasium.
"""

from spot_maniskill import tasks  # noqa: F401  (registers the environments)

__version__ = "0.1.0"
