"""No simulator truth in planning and execution.

`PrivilegedStateTrap` wraps every way the test knows to read the simulated world's state and records each
read made outside ``env.step``, ``env.reset`` and the env's ``evaluate()`` (which compute rewards and
success and may read the simulator):

- the env's accessors: ``object_poses``, ``current_scene``, ``episode_scene``, ``load_on``,
  ``free_object_ids``, ``sample_demo_move``, ``objects_static``, ``any_grasped``, ``grasped_objects``,
  ``geometry_key`` (true sizes), packing's ``_object_states``, ManiSkill's ``get_state`` / ``get_state_dict``, and the private
  ``_scenes`` / ``_geometry`` attributes (the class names in ``object_class_names`` are perception labels:
  allowed);
- ManiSkill's `Actor` struct (pose, velocities, ``get_state``, ``is_static``, contact forces, collision
  meshes) of every actor of the scene: the task objects, the table, the ground and packing's shelf;
- the SAPIEN objects under those actors (``Entity.pose``, their components' pose, velocities and AABBs),
  so that ``actor._objs[0].pose`` is caught as well;
- contacts and simulation state of the ManiSkill scene and its PhysX system, and ``agent.is_grasping``;
- the ``info`` dicts that ``env.step`` / ``env.reset`` return (success flags): reading one afterwards.

The robot's own state stays readable: ``agent.robot`` is an Articulation and ``agent.tcp`` a Link, neither an
`Actor`, and their SAPIEN entities are not trapped. An observation rendered outside a step (``observe`` /
``render_cloud`` call ``get_obs()``, which calls ``evaluate()`` through ``get_info()``) gets an empty
``evaluate()``: whatever the cloud is built from, it is not the simulator's success flags. Outside
step/reset, ``evaluate()`` itself may only be called once, from within `execute_plan` after the last step
(the episode's judge). The test then runs observe -> build_planner -> plan -> closed-loop `execute_plan` on one
short scene per task and asserts that nothing was read.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import sapien
from mani_skill.utils.structs.actor import Actor

from spot_maniskill.envs import make_env
from spot_maniskill.execution.closed_loop import execute_plan
from spot_maniskill.observation import observe
from spot_maniskill.pipeline import build_planner
from spot_maniskill.scene import Scene
from spot_maniskill.suites import SCENES_DIR

REPO = Path(__file__).resolve().parents[1]
HERE = str(Path(__file__).resolve())

ENV_ACCESSORS = (
    "object_poses",
    "current_scene",
    "episode_scene",
    "load_on",
    "free_object_ids",
    "sample_demo_move",
    "objects_static",
    "any_grasped",
    "grasped_objects",
    "geometry_key",
    "symbolic_state",
    "moves_to_goal",
    "_object_states",
    "get_state",
    "get_state_dict",
)
ENV_PRIVATE = ("_scenes", "_geometry")
LABEL_READERS = ("object_class_names",)
"""Env properties that read `ENV_PRIVATE` for the class names only (the segmentation's labels)."""
ACTOR_ACCESSORS = (
    "pose",
    "get_pose",
    "get_state",
    "linear_velocity",
    "angular_velocity",
    "get_linear_velocity",
    "get_angular_velocity",
    "is_static",
    "is_sleeping",
    "get_net_contact_forces",
    "get_net_contact_impulses",
    "get_collision_meshes",
    "get_first_collision_mesh",
)
ENTITY_ACCESSORS = ("pose", "get_pose")
COMPONENT_ACCESSORS = (
    "pose",
    "get_pose",
    "entity_pose",
    "get_entity_pose",
    "linear_velocity",
    "get_linear_velocity",
    "angular_velocity",
    "get_angular_velocity",
    "is_sleeping",
    "get_global_aabb_fast",
    "compute_global_aabb_tight",
)
SCENE_ACCESSORS = (
    "get_contacts",
    "get_pairwise_contact_forces",
    "get_pairwise_contact_impulses",
    "get_sim_state",
)
PX_ACCESSORS = ("get_contacts",)
AGENT_ACCESSORS = ("is_grasping",)
JUDGE = "execute_plan"
"""The one caller allowed to call ``evaluate()`` outside step/reset, after the last step: the episode's
judge (`execute_plan` reports the env's success)."""

_MISSING = object()


class PrivilegedStateRead(AssertionError):
    pass


@dataclass(frozen=True)
class Read:
    what: str
    where: tuple[str, ...]
    """Project frames, innermost first (``path:line in function``)."""

    def __str__(self) -> str:
        return f"{self.what} <- " + " <- ".join(self.where or ("?",))


def _project_frames(frame, limit: int = 8) -> tuple[str, ...]:
    out = []
    while frame is not None and len(out) < limit:
        path = frame.f_code.co_filename
        skip = path == HERE and (frame.f_code.co_name.startswith("_trap") or frame.f_code in _TRAP_CODES)
        if not skip and path.startswith(str(REPO)) and "/.venv/" not in path:
            out.append(f"{Path(path).relative_to(REPO)}:{frame.f_lineno} in {frame.f_code.co_name}")
        frame = frame.f_back
    return tuple(out)


class PrivilegedStateTrap:
    """Context manager: while active, every read of simulator state outside ``env.step`` / ``env.reset`` /
    ``evaluate()`` is appended to ``reads`` (and raises `PrivilegedStateRead` with ``strict=True``)."""

    def __init__(self, env, strict: bool = False):
        self.env = env
        self.base = env.unwrapped
        self.strict = strict
        self.reads: list[Read] = []
        self.evaluate_calls: list[tuple[tuple[str, ...], int]] = []
        """``evaluate()`` calls outside step/reset: (caller frames, env steps so far)."""
        self.blinded_observations = 0
        self.steps = 0
        self._allowed = 0  # inside step / reset / evaluate
        self._inside = 0  # inside a trapped accessor (its own nested reads are the same read)
        self._undo: list[tuple[object, str, object]] = []
        self._instance_undo: list[tuple[object, str]] = []
        self._keep: tuple = ()

    # --- bookkeeping -----------------------------------------------------------------------------------
    def _trap_hit(self, what: str) -> None:
        if self._allowed or self._inside:
            return
        read = Read(what, _project_frames(sys._getframe(1)))
        self.reads.append(read)
        if self.strict:
            raise PrivilegedStateRead(f"simulator state read outside step/reset/evaluate: {read}")

    def _trap_call(self, what: str, fn, *args, **kwargs):
        self._trap_hit(what)
        self._inside += 1
        try:
            return fn(*args, **kwargs)
        finally:
            self._inside -= 1

    def _trap_allowed(self, fn, *args, **kwargs):
        self._allowed += 1
        try:
            return fn(*args, **kwargs)
        finally:
            self._allowed -= 1

    def report(self) -> str:
        lines = [str(r) for r in self.reads[:20]]
        if len(self.reads) > 20:
            lines.append(f"... and {len(self.reads) - 20} more")
        return "\n".join(lines)

    # --- patching ----------------------------------------------------------------------------------------
    def _set_class_attr(self, cls, name: str, value) -> None:
        self._undo.append((cls, name, cls.__dict__.get(name, _MISSING)))
        setattr(cls, name, value)

    def _trap_class(self, cls, names, members, label: str) -> None:
        """Wrap ``cls.<name>`` (property or method, looked up through the MRO) for the objects that
        ``members(obj)`` selects; others pass straight through."""
        trap = self
        for name in names:
            owner = next((c for c in cls.__mro__ if name in c.__dict__), None)
            if owner is None:
                continue
            orig = owner.__dict__[name]
            what = f"{label}.{name}"
            if isinstance(orig, property):

                def _trap_get(obj, _fget=orig.fget, _what=what):
                    if members(obj):
                        return trap._trap_call(_what, _fget, obj)
                    return _fget(obj)

                self._set_class_attr(cls, name, property(_trap_get, orig.fset, orig.fdel, orig.__doc__))
            elif callable(fn := getattr(owner, name)):

                def _trap_method(obj, *args, _fn=fn, _what=what, **kwargs):
                    if members(obj):
                        return trap._trap_call(_what, _fn, obj, *args, **kwargs)
                    return _fn(obj, *args, **kwargs)

                self._set_class_attr(cls, name, _trap_method)

    def _set_instance_attr(self, obj, name: str, value) -> None:
        obj.__dict__[name] = value
        self._instance_undo.append((obj, name))

    def _trap_instance(self, obj, names, label: str) -> None:
        for name in names:
            fn = getattr(obj, name, None)
            if fn is None or not callable(fn):
                continue

            def _trap_bound(*args, _fn=fn, _what=f"{label}.{name}", **kwargs):
                return self._trap_call(_what, _fn, *args, **kwargs)

            self._set_instance_attr(obj, name, _trap_bound)

    def _refresh(self) -> None:
        """(Re)collect the trapped objects and (re)install the per-instance traps: a reconfiguring reset
        builds a new scene, new actors and a new agent."""
        for obj, name in self._instance_undo:
            if obj is not self.base:
                obj.__dict__.pop(name, None)
        self._instance_undo = [(o, n) for o, n in self._instance_undo if o is self.base]
        base = self.base
        actors = list(base.scene.actors.values())
        entities = [e for a in actors for e in a._objs]
        components = [c for e in entities for c in e.components]
        self._keep = (actors, entities, components)  # alive, so the SAPIEN wrappers keep their identity
        self.actor_ids = {id(a) for a in actors}
        self.entity_ids = {id(e) for e in entities}
        self.component_ids = {id(c) for c in components}
        self.px = base.scene.px
        self._trap_instance(base.scene, SCENE_ACCESSORS, "scene")
        self._trap_instance(base.agent, AGENT_ACCESSORS, "agent")
        for cls in {type(c) for c in components} - self._component_classes:
            self._trap_class(
                cls, COMPONENT_ACCESSORS, lambda o: id(o) in self.component_ids, "sapien component"
            )
            self._component_classes.add(cls)

    def __enter__(self) -> PrivilegedStateTrap:
        base, trap = self.base, self
        self._component_classes: set[type] = set()
        # the allowed contexts
        step, reset, evaluate = base.step, base.reset, base.evaluate

        def _trap_step(*args, **kwargs):
            out = self._trap_allowed(step, *args, **kwargs)
            self.steps += 1
            return (*out[:4], _WatchedInfo(out[4], self, "env.step info"))

        def _trap_reset(*args, **kwargs):
            self._allowed += 1
            try:
                obs, info = reset(*args, **kwargs)
                self._refresh()
            finally:
                self._allowed -= 1
            return obs, _WatchedInfo(info, self, "env.reset info")

        def _trap_evaluate(*args, **kwargs):
            if not self._allowed:
                caller = sys._getframe(1)
                if caller.f_code.co_name == "get_info" and caller.f_back.f_code.co_name == "get_obs":
                    self.blinded_observations += 1
                    return {}  # an observation outside a step: no success flags may flow into it
                self.evaluate_calls.append((_project_frames(caller), self.steps))
            return self._trap_allowed(evaluate, *args, **kwargs)

        self._set_instance_attr(base, "step", _trap_step)
        self._set_instance_attr(base, "reset", _trap_reset)
        self._set_instance_attr(base, "evaluate", _trap_evaluate)
        self._trap_instance(base, ENV_ACCESSORS, "env")
        # private state: a data descriptor on the env class wins over the instance's __dict__
        env_cls = type(base)
        for name in ENV_PRIVATE:

            def _trap_private_get(obj, _name=name):
                if obj is base:
                    trap._trap_hit(f"env.{_name}")
                return obj.__dict__[_name]

            def _trap_private_set(obj, value, _name=name):
                obj.__dict__[_name] = value

            self._set_class_attr(env_cls, name, property(_trap_private_get, _trap_private_set))
        for name in LABEL_READERS:
            orig = next(c.__dict__[name] for c in env_cls.__mro__ if name in c.__dict__)

            def _trap_label(obj, _fget=orig.fget):
                trap._inside += 1
                try:
                    return _fget(obj)
                finally:
                    trap._inside -= 1

            self._set_class_attr(env_cls, name, property(_trap_label))
        # the objects' actors and what lies under them
        self._trap_class(Actor, ACTOR_ACCESSORS, lambda o: id(o) in self.actor_ids, "Actor")
        self._trap_class(sapien.Entity, ENTITY_ACCESSORS, lambda o: id(o) in self.entity_ids, "sapien.Entity")
        self._trap_class(type(base.scene.px), PX_ACCESSORS, lambda o: o is self.px, "physx system")
        self._refresh()
        return self

    def __exit__(self, *exc) -> None:
        for obj, name in reversed(self._instance_undo):
            obj.__dict__.pop(name, None)
        for cls, name, prior in reversed(self._undo):
            if prior is _MISSING:
                delattr(cls, name)
            else:
                setattr(cls, name, prior)
        self._undo, self._instance_undo, self._keep = [], [], ()


class _WatchedInfo(dict):
    """The ``info`` an env step/reset returned; reading it afterwards is a read of simulator state."""

    def __init__(self, data, trap: PrivilegedStateTrap, label: str):
        super().__init__(data)
        self._trap, self._label = trap, label

    def __getitem__(self, key):
        self._trap._trap_hit(f"{self._label}[{key!r}]")
        return super().__getitem__(key)

    def get(self, key, default=None):
        self._trap._trap_hit(f"{self._label}.get({key!r})")
        return super().get(key, default)

    def items(self):
        self._trap._trap_hit(f"{self._label}.items()")
        return super().items()

    def values(self):
        self._trap._trap_hit(f"{self._label}.values()")
        return super().values()


_TRAP_CODES = {
    f.__code__ for f in (_WatchedInfo.__getitem__, _WatchedInfo.get, _WatchedInfo.items, _WatchedInfo.values)
}


# --- scenes --------------------------------------------------------------------------------------------
def _packing_one_move() -> Scene:
    """``constrained_packing/000.json`` with blocks 1-3 already at the packed board poses its generator
    recorded (``meta.packing.poses``) and block 0 on the table: one move left (the full scene's four moves
    take ~1 min to execute on this machine)."""
    scene = Scene.load(SCENES_DIR / "constrained_packing" / "000.json")
    packed = scene.meta["packing"]["poses"]
    d = scene.to_dict()
    for o in d["objects"]:
        if o["id"] != 0:
            o["pose"] = packed[o["id"]]
    return Scene.from_dict(d)


def _bussing_one_move(env) -> Scene:
    """A two-plates scene one move from the goal (the cup onto the stack; the shipped suites start at two
    moves, ~45 s of execution here), drawn by the env's own sampler."""
    scene = env.unwrapped.sample_scene(np.random.default_rng(0), plan_length=1)
    assert scene.meta["plan_length"] == 1, scene.meta
    return scene


def _run_episode(env, scene: Scene, trap: PrivilegedStateTrap, **models):
    """What `spot_maniskill.run` does, minus the recording: reset, observe, plan, execute closed loop."""
    obs, _ = env.reset(seed=0, options={"scene": scene})
    cloud = observe(env, obs)
    planner = build_planner(env.unwrapped.env_id, scene.goal, "spot", **models)
    rng = np.random.default_rng(0)
    plan = planner.plan(cloud, rng)
    assert plan.found, plan.stats.reason
    result = execute_plan(env, plan, planner_fn=lambda c: planner.plan(c, rng), closed_loop=True, cloud=cloud)
    return plan, result


def _assert_clean(trap: PrivilegedStateTrap, result) -> None:
    assert not trap.reads, "simulator state read outside step/reset/evaluate:\n" + trap.report()
    assert trap.steps == result.env_steps > 0
    assert trap.blinded_observations >= len(result.steps)  # each step's re-observation, at least
    # evaluate() outside step/reset: only the judge, once, after the last step
    assert len(trap.evaluate_calls) == 1, trap.evaluate_calls
    ((where, at_step),) = trap.evaluate_calls
    assert any(f.endswith(f" in {JUDGE}") for f in where), where
    assert at_step == trap.steps, (at_step, trap.steps)


ORACLE = dict(placement="oracle", object_suggester="uniform", deviation="none")


@pytest.fixture(scope="module")
def stacking():
    e = make_env("SpotBlockStacking", control_mode="pd_joint_pos")
    yield e
    e.close()


@pytest.mark.sim
def test_the_trap_catches_reads_outside_step_reset_and_evaluate(stacking):
    env, base = stacking, stacking.unwrapped
    env.reset(seed=0, options={"scene": Scene.load(SCENES_DIR / "block_stacking" / "len1" / "000.json")})
    red = base.objects[0]
    actor_pose, entity_pose = Actor.__dict__["pose"], sapien.Entity.__dict__["pose"]
    with PrivilegedStateTrap(env) as trap:
        # allowed: the robot's own state, stepping, resetting, evaluating, rendering a cloud
        hold = np.hstack([base.agent.robot.get_qpos()[0, :7].numpy(), 1.0])
        _ = (
            base.agent.tcp.pose,
            base.agent.robot.pose,
            base.agent.robot.get_qpos(),
            base.agent.tcp.linear_velocity,
        )
        _, _, _, _, info = env.step(hold)
        flags = base.evaluate()
        observe(env)
        assert not trap.reads, trap.report()
        assert trap.steps == 1 and trap.blinded_observations == 1
        assert len(trap.evaluate_calls) == 1 and trap.evaluate_calls[0][0][0].endswith(
            "in test_the_trap_catches_reads_outside_step_reset_and_evaluate"
        )
        assert bool(flags["success"][0]) is False  # evaluate itself reads poses: allowed
        # every actor of the scene is trapped, the robot's links are not
        for actor in (*base.objects, base.table_scene.table):
            assert id(actor) in trap.actor_ids, actor.name
        assert not any(id(link._objs[0].entity) in trap.entity_ids for link in base.agent.robot.links)
        # not allowed
        reads = {
            "env.object_poses": lambda: base.object_poses(),
            "env.current_scene": lambda: base.current_scene(),
            "env.episode_scene": lambda: base.episode_scene(),
            "env.load_on": lambda: base.load_on(1),
            "env.free_object_ids": lambda: base.free_object_ids(),
            "env.objects_static": lambda: base.objects_static(),
            "env.any_grasped": lambda: base.any_grasped(),
            "env.grasped_objects": lambda: base.grasped_objects(),
            "env.geometry_key": lambda: base.geometry_key(),
            "env.get_state": lambda: base.get_state(),
            "env.get_state_dict": lambda: base.get_state_dict(),
            "env._scenes": lambda: base._scenes,
            "env._geometry": lambda: base._geometry,
            "Actor.pose": lambda: red.pose,
            "Actor.get_state": lambda: red.get_state(),
            "Actor.linear_velocity": lambda: red.linear_velocity,
            "Actor.angular_velocity": lambda: red.angular_velocity,
            "Actor.get_linear_velocity": lambda: red.get_linear_velocity(),
            "Actor.get_angular_velocity": lambda: red.get_angular_velocity(),
            "Actor.is_static": lambda: red.is_static(),
            "Actor.get_net_contact_forces": lambda: red.get_net_contact_forces(),
            "Actor.get_collision_meshes": lambda: red.get_collision_meshes(),
            "sapien.Entity.pose": lambda: red._objs[0].pose,
            "sapien.Entity.get_pose": lambda: red._objs[0].get_pose(),
            "sapien component.linear_velocity": lambda: red._bodies[0].linear_velocity,
            "sapien component.entity_pose": lambda: red._bodies[0].entity_pose,
            "agent.is_grasping": lambda: base.agent.is_grasping(red),
            "scene.get_contacts": lambda: base.scene.get_contacts(),
            "scene.get_pairwise_contact_forces": lambda: base.scene.get_pairwise_contact_forces(
                base.agent.finger1_link, red
            ),
            "scene.get_sim_state": lambda: base.scene.get_sim_state(),
            "physx system.get_contacts": lambda: base.scene.px.get_contacts(),
            "env.step info['success']": lambda: info["success"],
        }
        table = base.table_scene.table
        reads["Actor.pose (table)"] = lambda: table.pose
        for what, read in reads.items():
            n = len(trap.reads)
            read()
            assert len(trap.reads) == n + 1, (what, trap.reads[n:])  # one record per read, none nested
            assert trap.reads[-1].what == what.split(" (")[0], (what, trap.reads[-1])
            assert trap.reads[-1].where[0].endswith("in <lambda>"), trap.reads[-1]
        # strict mode raises
        trap.strict = True
        with pytest.raises(PrivilegedStateRead, match="Actor.pose"):
            _ = red.pose
    # everything is restored
    assert Actor.__dict__["pose"] is actor_pose and sapien.Entity.__dict__["pose"] is entity_pose
    assert "linear_velocity" not in Actor.__dict__
    assert all(n not in base.__dict__ for n in ("step", "reset", "evaluate", "object_poses"))
    assert (
        all(n not in base.scene.__dict__ for n in SCENE_ACCESSORS)
        and "is_grasping" not in base.agent.__dict__
    )
    assert "_scenes" not in type(base).__dict__ and base._scenes
    _ = red.pose, base.object_poses(), red._objs[0].pose, red._bodies[0].linear_velocity


@pytest.mark.sim
def test_block_stacking_learned_models_read_no_simulator_state(stacking):
    scene = Scene.load(SCENES_DIR / "block_stacking" / "len1" / "000.json")
    with PrivilegedStateTrap(stacking) as trap:
        plan, result = _run_episode(stacking, scene, trap)  # the shipped learned models (the defaults)
    assert result.success, result.to_dict()
    _assert_clean(trap, result)


@pytest.mark.sim
def test_the_dp3_agent_reads_no_simulator_state(stacking):
    """DP3 in a ManiSkill loop: its clouds and the robot's own state from ``obs``, nothing else."""
    import torch

    from spot_maniskill.baselines.dp3.agent import DP3Agent
    from spot_maniskill.baselines.dp3.model import DP3Config, DP3Policy, Normalizer

    c = DP3Config(
        encoder_widths=(16,), encoder_dim=16, state_widths=(16,), down_dims=(16, 32), step_embed_dim=16
    )
    torch.manual_seed(0)
    policy = DP3Policy(
        c, Normalizer(torch.zeros(9), torch.ones(9)), Normalizer(-torch.ones(8), torch.ones(8))
    )
    agent = DP3Agent(stacking, policy.eval(), num_points=64)
    with PrivilegedStateTrap(stacking) as trap:
        obs, _ = stacking.reset(
            seed=0, options={"scene": Scene.load(SCENES_DIR / "block_stacking" / "len1" / "000.json")}
        )
        for _ in range(c.n_action_steps + 1):
            obs, *_ = stacking.step(agent(obs))
    assert not trap.reads, "simulator state read outside step/reset/evaluate:\n" + trap.report()
    assert agent.n_predictions == 2 and trap.blinded_observations >= 3


@pytest.mark.sim
def test_constrained_packing_reads_no_simulator_state():
    env = make_env("SpotConstrainedPacking", control_mode="pd_joint_pos")
    try:
        with PrivilegedStateTrap(env) as trap:
            plan, result = _run_episode(env, _packing_one_move(), trap, **ORACLE)
            assert id(env.unwrapped.shelf) in trap.actor_ids  # the shelf's actor is trapped too
    finally:
        env.close()
    assert result.success, result.to_dict()
    _assert_clean(trap, result)


@pytest.mark.sim
def test_table_bussing_reads_no_simulator_state():
    env = make_env("SpotTableBussing", control_mode="pd_joint_pos")
    try:
        scene = _bussing_one_move(env)
        with PrivilegedStateTrap(env) as trap:
            plan, result = _run_episode(env, scene, trap, **ORACLE)
    finally:
        env.close()
    assert result.success, result.to_dict()
    _assert_clean(trap, result)
