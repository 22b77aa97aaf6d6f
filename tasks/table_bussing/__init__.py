"""Table bussing: stack plates, bowls and cups onto one reference plate (SPOT's real-world task, simulated).

`TASK` is the task's definition: the env (`env.py`), the planner's goal on clouds (`goal.py`), the
tableware geometry (`tableware.py`) and stacking rule (`rules.py`), and the settings of the planner, the
learned models and the executor.
"""

from spot_maniskill.learning.mde import MDELabels
from spot_maniskill.learning.modes import ModeSampling
from spot_maniskill.planners.oracles import OracleConfig
from spot_maniskill.task import TaskDefinition
from spot_maniskill.tasks.table_bussing.config import ENV_ID, VARIANTS, TableBussingConfig
from spot_maniskill.tasks.table_bussing.env import SpotTableBussingEnv
from spot_maniskill.tasks.table_bussing.goal import TableBussingGoal, make_goal
from spot_maniskill.tasks.table_bussing.rules import ACCEPTS

TASK = TaskDefinition(
    env_id=ENV_ID,
    env_class=SpotTableBussingEnv,
    make_goal=make_goal,
    scene_folder="table_bussing",
    # With 4 placements per object instead of 3, 4 of the 5 failed searches of 200 fresh scenes plan (a bowl
    # into the bowl on the reference, a plate or bowl onto the reference from the table).
    placements_per_object=4,
    # Fresh scenes that plan need at most ~120 expansions (both 200-scene suites); at ~0.12 s an expansion
    # on one core, a search that finds nothing reports "no plan" in ~20 s instead of ~30.
    max_expansions=150,
    # Sized on four dishes; seven get 263 (their plans are about twice as long, with more children per
    # expansion: 50 development scenes of seven needed up to 142).
    budget_objects=4,
    collision={"size_xy": 0.8},
    # Rim pinches pre-shape the fingers to 0.9 x the rim radius (a cup 3 cm, a bowl 6.5 cm, a plate fully
    # open) and close from there over 8 control steps instead of closing 8 cm in one. Pinches whose outer
    # finger would come down within 5 mm of a neighbour (a cup standing 2 cm from a bowl's lip) are tried
    # last. The lift and the retreat start from the measured joints: a dish placed on a support higher
    # than predicted holds the arm up, and the retreat's planned path would first push the open fingers
    # down by that much. A dish lying on its side (a dropped cup) is set upright before anything else.
    # Releases open the fingers over 16 control steps: opened at once, a squeezed cup lip pops out of the
    # pinch and the cup falls off the top of a tower.
    executor={
        "rim_opening": 0.9,
        "finger_clearance": 0.005,
        "lift_slowdown": 4,
        "transit_slowdown": 2,
        "measured_start": ("lift", "retreat"),
        "right_lying": True,
        "reobserve_held": True,
        "soft_release_steps": 16,
    },
    # Both a segment seed per support and a radius: a plate onto the cup topping a half-hidden stack, or
    # the reference plate back onto the table, carry 5-20 % of the mass but without a seed per segment
    # lose all k picks to the table or the fully visible plate, and without a radius a plate's table
    # picks bunch within 3 cm of each other. With a 5 % floor, the last moves of 5-step scenes onto the
    # top of a two- or three-dish tower (a cup into the bowl topping it, a bowl onto it) were never
    # proposed; with 2 % they are.
    mode_sampling=ModeSampling(min_segment_mass=0.02, radius_scale=1.0),
    # 4 objects: 3 is a clean move. With carried loads the raw labels reach 70, and scaled over that range
    # a dish that falls off its host (raw 4-5) would score only ~0.03.
    mde_labels=MDELabels(eps=0.01, clip_max=8.0, objects=4),
    snaps=("support_snap",),
    feasibility={
        "class_rules": {"accepts": ACCEPTS},
        "centred_support": {"support_tolerance": 0.005},
        "top_down": {"max_overhang": 0.01},
    },
    # Table spots over the env's whole spawn area (dish centres x in [-0.25, 0.15], y in [-0.25, 0.25]):
    # the oracle's default +-0.2 m region has no free spot for a 22 cm plate.
    oracle=OracleConfig(
        accepts=ACCEPTS, tops_only=True, workspace_min=(-0.36, -0.36), workspace_max=(0.26, 0.36)
    ),
)

__all__ = ["TASK", "VARIANTS", "SpotTableBussingEnv", "TableBussingConfig", "TableBussingGoal"]
