"""gymnasium-robotics ``FetchReach-v4`` in MuJoCo MJX: a jit-able, vmap-able port.

The model is the reference's own: ``fetch/reach.xml`` (with ``shared.xml``, ``robot.xml`` and
the meshes) is read from the installed ``gymnasium_robotics`` package, never copied, and edited
in memory through :class:`mujoco.MjSpec` where MJX needs it:

* **contacts** (option ``contacts``): the reference model collides every robot mesh with
  everything. In random-action episodes the only contacts that occur are the base on the floor
  (always: four hull vertices within the 0.001 margin), the two gripper fingers (boxes) on the
  table (a box), and rarely the upper arm against the head. ``"reduced"`` (default) keeps the
  first two: finger–table as box–box pairs, and base–floor through four small spheres placed at
  the reference's own contact vertices (same points, distances and mixed contact parameters);
  ``"none"`` switches contacts off; ``"all"`` keeps every reference contact with the mesh
  margins moved into the floor (slow to compile). See :func:`mjx_model_spec`.
* **solver iterations** (options ``iterations``, ``ls_iterations``): the reference solves with
  Newton, 100 iterations and 50 line-search iterations at tolerance 1e-8; MJX caps both
  (default 4 and 8; plain MuJoCo with these caps stays within ~4e-6 m of the reference).
* **weld reference acceleration**: MuJoCo's C engine subtracts ``J̇v`` from the reference
  acceleration of weld rows; MJX's JAX implementation does not, which alone moves the gripper
  ~1.4 cm from the reference in an episode. The physics step adds the term back
  (:func:`weld_jdotv`); with it, float64 MJX matches plain MuJoCo to ~1e-15.
* **Cholesky without LAPACK** on the CPU (:mod:`envs.mjx_linalg`): MJX's mass-matrix and
  Newton-Hessian factorisations are traced with plain JAX ops, because jaxlib 0.10's batched
  LAPACK ``potrf`` can deadlock XLA's CPU thread pool (10 vmapped training seeds hung).

Dynamics of one environment step (the reference's ``MujocoFetchEnv.step``):

1. ``a = clip(action, -1, 1)``; the mocap is reset to the gripper body pose
   (``reset_mocap2body_xpos``), then ``mocap_pos += 0.05 a[:3]`` and
   ``mocap_quat += (1, 0, 1, 0)`` (MuJoCo normalises the quaternion); the gripper action
   ``a[3]`` is ignored (blocked gripper).
2. 20 physics steps of 0.002 s (``mj_step``).
3. The two finger joints are set to 0 and the kinematics recomputed (``_step_callback``).
4. Observation ``o = [p_grip, q_fingers, v_grip·dt, qd_fingers·dt]`` with ``dt = 0.04`` s and
   ``v_grip = J_p(grip site) qd``; achieved goal ``p_grip``; reward
   ``r = -[‖p_grip - g‖ > 0.05]``; success ``‖p_grip - g‖ < 0.05``; never terminated;
   truncated when ``step_count >= 50``.

Physics backends (``envs.make("FetchReach-v4", physics=...)``): ``"mjx"`` is the MJX port
above (:class:`FetchReach`); ``"c"`` (:class:`FetchReachC`) runs the reference's own model,
unmodified, on the MuJoCo C engine from inside ``jit`` (one batched host callback per
step, float64 state carried exactly, :mod:`envs.mujoco_c`): one step from a reference state
gives the reference's next ``qpos`` to the last bit, contacts included; ``"auto"`` (default)
is C on the CPU and, on an accelerator, ``"warp"`` where MJX-Warp can run
(:func:`envs.mujoco_c.warp_usable`), else ``"mjx"``. ``impl=`` is MJX's and names its physics
(``"jax"``: ``"mjx"``, ``"warp"``: ``"warp"``). MJX-Warp (``physics="warp"`` or
``impl="warp"``, NVIDIA GPUs; the CPU too, slowly) sizes its contact and constraint buffers
with :func:`warp_buffer_sizes` for each batch it steps (:func:`over_copies`), carries
:class:`WarpData` as the state, gives each step the velocities of its own state
(:meth:`FetchReach._warp_velocities`), and by default runs an env step's 20 physics steps in
one MJX-Warp call (:func:`envs.mjx_warp.multi_step`).

The start state is deterministic and computed once, at construction, on the CPU with plain
MuJoCo and the unmodified reference model, exactly as the reference's ``_env_setup``: slides
set to ``(0.4049, 0.48, 0)``, mocap welds reset, the mocap placed at
``p_grip + (-0.498, 0.005, -0.431 + 0.2)`` with quaternion ``(1, 0, 1, 0)``, then 10 × 20
``mj_step``. The goal is ``g = p_grip,0 + U(-0.15, 0.15)^3`` (FetchReach has no object, so
``target_in_the_air`` and ``target_offset`` do not enter).
"""

# ruff: noqa: E402  (mujoco.mjx is imported after envs.mjx_import silences its Warp notices)
from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.mjx_import import import_mjx

import_mjx()

from brax.envs.base import Env, State
from mujoco import mjx
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src.smooth import com_vel as mjx_com_vel
from mujoco.mjx._src.support import jac_dot

from envs import mujoco_c
from envs.base import check_options
from envs.mjx_linalg import plain_cholesky
from envs.mjx_warp import VELOCITIES as WARP_VELOCITIES
from envs.mjx_warp import (  # noqa: F401  (contact_pairs, warp_buffer_sizes: re-exported)
    WarpData,
    batch_data,
    contact_pairs,
    multi_step,
    over_copies,
    warp_buffer_sizes,
)
from envs.mjx_warp import put_data as put_warp_data
from envs.mjx_warp import put_model as put_warp_model

# --- reference constants (gymnasium_robotics/envs/fetch/reach.py, fetch_env.py) ----------
N_SUBSTEPS = 20
EPISODE_LENGTH = 50
TARGET_RANGE = 0.15
DISTANCE_THRESHOLD = 0.05
POS_CTRL_SCALE = 0.05
GRIPPER_ROTATION = (1.0, 0.0, 1.0, 0.0)
GRIPPER_EXTRA_HEIGHT = 0.2
INITIAL_SLIDES = {"robot0:slide0": 0.4049, "robot0:slide1": 0.48, "robot0:slide2": 0.0}
GRIPPER_OFFSET = (-0.498, 0.005, -0.431 + GRIPPER_EXTRA_HEIGHT)
FINGER_JOINTS = ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")
FINGER_GEOMS = ("robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
GRIP_SITE = "robot0:grip"
GRIPPER_BODY = "robot0:gripper_link"
TABLE_BODY = "table0"
TABLE_GEOM = "table0:geom"  # unnamed in the reference XML; named here
FLOOR_GEOM = "floor0"
BASE_GEOM = "robot0:base_link"
CONTACT_CHOICES = ("reduced", "none", "all")
#: ``warp_calls`` of :class:`FetchReach` on MJX-Warp (``warp_velocities``:
#: :data:`WARP_VELOCITIES`, those of :func:`envs.mjx_warp.multi_step`).
WARP_CALLS = ("step", "substep")
BASE_SPHERE_RADIUS = 0.01
EVAL_GRID = 5


def reference_xml_path() -> str:
    """Path of ``fetch/reach.xml`` inside the installed ``gymnasium_robotics`` package."""
    import gymnasium_robotics

    root = os.path.dirname(gymnasium_robotics.__file__)
    return os.path.join(root, "envs", "assets", "fetch", "reach.xml")


def reference_model() -> mujoco.MjModel:
    """The unmodified reference model, as ``FetchReach-v4`` loads it."""
    return mujoco.MjModel.from_xml_path(reference_xml_path())


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise ValueError(f"{name!r} is not part of the FetchReach model")
    return i


def reset_mocap_welds(model: mujoco.MjModel) -> None:
    """The reference's ``reset_mocap_welds``: weld data ``[:7] = (0, 0, 0, 0, 0, 0, 1)``.

    Anchor and relative position become 0 and the first entry of the relative quaternion 1;
    it edits ``model.eq_data`` in place, as the reference does on its own model.
    """
    for i in range(model.neq):
        if int(model.eq_type[i]) == int(mujoco.mjtEq.mjEQ_WELD):
            model.eq_data[i, :7] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def reference_start_data(model: mujoco.MjModel) -> mujoco.MjData:
    """The reference's deterministic start state (``_env_setup``), with plain MuJoCo on the CPU.

    Slides set to their initial values, :func:`reset_mocap_welds` (which edits
    ``model.eq_data``, as the reference does), ``mj_forward``, the mocap placed at
    ``p_grip + (-0.498, 0.005, -0.231)`` with quaternion ``(1, 0, 1, 0)``, then 10 × 20
    ``mj_step``. Returns the ``MjData`` (float64) as the last ``mj_step`` left it: its
    ``site_xpos`` is the reference's ``initial_gripper_xpos`` (computed before that step's
    integration).
    """
    data = mujoco.MjData(model)
    for name, value in INITIAL_SLIDES.items():
        data.qpos[model.jnt_qposadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = value
    reset_mocap_welds(model)
    mujoco.mj_forward(model, data)
    site = _id(model, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE)
    mocap = model.body_mocapid[_id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0:mocap")]
    data.mocap_pos[mocap] = np.asarray(GRIPPER_OFFSET) + data.site_xpos[site]
    data.mocap_quat[mocap] = GRIPPER_ROTATION
    for _ in range(10):
        mujoco.mj_step(model, data, nstep=N_SUBSTEPS)
    return data


def base_floor_points(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The base mesh's floor-contact vertices in the base body frame, (k, 3).

    MuJoCo's plane–mesh collision puts a contact at ``v - ½ dist n`` for each of (up to four)
    hull vertices ``v`` within the margin of the plane; the base hardly moves (its slides have
    damping 1e11), so these vertices stay the same. Recovered from the contacts of ``data``:
    ``v = pos + ½ dist n``.
    """
    base = _id(model, mujoco.mjtObj.mjOBJ_GEOM, BASE_GEOM)
    floor = _id(model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
    body = model.geom_bodyid[base]
    rot = data.xmat[body].reshape(3, 3)
    points = []
    for c in data.contact[: data.ncon]:
        if {int(c.geom1), int(c.geom2)} == {base, floor}:
            vertex = c.pos + 0.5 * c.dist * c.frame[:3]
            points.append(rot.T @ (vertex - data.xpos[body]))
    if not points:
        raise ValueError("FetchReach: no base-floor contact in the start state")
    return np.array(points)


def mjx_model_spec(
    contacts: str = "reduced", base_points: np.ndarray | None = None
) -> mujoco.MjSpec:
    """The reference model as an :class:`mujoco.MjSpec`, edited for MJX.

    ``contacts``:
      ``"reduced"`` (default): the two finger boxes against the table box, and the base against
      the floor, where the base mesh is replaced by small spheres at ``base_points`` (its
      floor-contact vertices, :func:`base_floor_points`), each touching the floor at the same
      point and distance, with the base geom's contact parameters (margin included). No other
      pair is generated (``contype``/``conaffinity`` bits: table 1/0, fingers 0/1, base spheres
      2/0, floor 0/2, every other geom 0/0). Contact parameters are mixed from the geoms, as in
      the reference.
      ``"none"``: contacts disabled.
      ``"all"``: every reference contact. MJX refuses non-zero margins on meshes; MuJoCo
      activates a contact below ``margin`` and acts on ``dist - margin``, so the meshes' 0.001
      margin against the floor is moved into the floor (raised by 0.001) and every geom margin
      set to 0 (mesh–mesh, mesh–box and finger–table pairs lose their margin).
    """
    if contacts not in CONTACT_CHOICES:
        raise ValueError(f"contacts must be one of {CONTACT_CHOICES}, got {contacts!r}")
    spec = mujoco.MjSpec.from_file(reference_xml_path())
    spec.body(TABLE_BODY).geoms[0].name = TABLE_GEOM
    floor = spec.geom(FLOOR_GEOM)
    base = spec.geom(BASE_GEOM)
    if contacts == "none":
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        for geom in spec.geoms:
            geom.contype = 0
            geom.conaffinity = 0
    elif contacts == "reduced":
        if base_points is None:
            raise ValueError('contacts="reduced" needs base_points (base_floor_points)')
        bits = {TABLE_GEOM: (1, 0), FLOOR_GEOM: (0, 2)}
        bits.update({name: (0, 1) for name in FINGER_GEOMS})
        for geom in spec.geoms:
            geom.contype, geom.conaffinity = bits.get(geom.name, (0, 0))
        # The base body has an explicit <inertial>, so these geoms add no mass.
        body = spec.body("robot0:base_link")
        for i, point in enumerate(np.asarray(base_points)):
            body.add_geom(
                name=f"{BASE_GEOM}:floor{i}",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[BASE_SPHERE_RADIUS, 0.0, 0.0],
                pos=point + np.array([0.0, 0.0, BASE_SPHERE_RADIUS]),
                contype=2,
                conaffinity=0,
                condim=base.condim,
                friction=base.friction,
                solref=base.solref,
                solimp=base.solimp,
                solmix=base.solmix,
                margin=base.margin,
                gap=base.gap,
                priority=base.priority,
                group=5,
                rgba=[0.0, 0.0, 0.0, 0.0],
            )
    else:
        floor.pos = floor.pos + np.array([0.0, 0.0, base.margin - floor.margin])
        for geom in spec.geoms:  # MJX refuses any margin in a pair with a mesh
            geom.margin = 0.0
    for geom in spec.geoms:
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            geom.margin = 0.0
    return spec


def _ancestor_dof_mask(model: mujoco.MjModel, body: int) -> np.ndarray:
    """(nv,) bool: dofs that move ``body`` (the nonzero columns of its Jacobian)."""
    chain = set()
    b = body
    while b > 0:
        chain.add(b)
        b = model.body_parentid[b]
    return np.array([model.dof_bodyid[i] in chain for i in range(model.nv)])


def _quat_conj(q: jax.Array) -> jax.Array:
    """``(w, -x, -y, -z)`` (``mju_negQuat``)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def _quat_deriv(q: jax.Array, omega: jax.Array) -> jax.Array:
    """``q̇ = ½ (0, ω) ⊗ q`` for a world-frame angular velocity ω (``mju_derivQuat``)."""
    return 0.5 * mjx_math.quat_mul(jnp.concatenate([jnp.zeros((1,), q.dtype), omega]), q)


def weld_jdotv(m: mjx.Model, d: mjx.Data, body1: int, body2: int, relquat, torquescale):
    """``J̇ v`` of a body–body weld (6,), the term MuJoCo ≥ 3.x subtracts from ``efc_aref``.

    MuJoCo's C engine (``mj_referenceConstraint`` → ``mj_Jdotv``) sets the reference
    acceleration of connect/weld rows to ``a_ref = -b J v - k i r - J̇ v``; MJX's JAX
    implementation omits ``J̇ v``, and on FetchReach's mocap weld that alone moves the gripper
    by about 1.4 cm over an episode. With the anchors at the body origins (the reference's
    ``reset_mocap_welds`` zeroes them), ``r = J₁ - J₂`` in translation and, in rotation,
    ``½ vec(q̄₂ ⊗ (J₁ - J₂)v ⊗ q₁ q_rel)``·torquescale, whose time derivative gives

      translation: ``J̇v[:3] = J̇ₚ(p₁) v - J̇ₚ(p₂) v``
      rotation:    ``J̇v[3:] = ½ vec(q̄̇₂ ⊗ Δω ⊗ q₀ᵣ + q̄₂ ⊗ Δ(J̇ᵣv) ⊗ q₀ᵣ + q̄₂ ⊗ Δω ⊗ q̇₀ᵣ)``·ts

    with ``q₀ᵣ = q₁ ⊗ q_rel``, ``Δω = ω₁ - ω₂`` (from ``cvel``), ``q̇ = ½ (0, ω) ⊗ q``.
    Needs ``d`` after ``fwd_velocity`` (``cvel``, ``cdof_dot``).
    """
    jp1, jr1 = jac_dot(m, d, d.xpos[body1], body1)
    jp2, jr2 = jac_dot(m, d, d.xpos[body2], body2)
    trans = d.qvel @ jp1 - d.qvel @ jp2
    djrdv = d.qvel @ jr1 - d.qvel @ jr2
    q1, q2 = d.xquat[body1], d.xquat[body2]
    w1, w2 = d.cvel[body1, :3], d.cvel[body2, :3]
    dw = w1 - w2
    q0r = mjx_math.quat_mul(q1, relquat)
    q0r_dot = mjx_math.quat_mul(_quat_deriv(q1, w1), relquat)
    negq2 = _quat_conj(q2)
    negq2_dot = _quat_conj(_quat_deriv(q2, w2))
    t1 = mjx_math.quat_mul(mjx_math.quat_mul_axis(negq2_dot, dw), q0r)
    t2 = mjx_math.quat_mul(mjx_math.quat_mul_axis(negq2, djrdv), q0r)
    t3 = mjx_math.quat_mul(mjx_math.quat_mul_axis(negq2, dw), q0r_dot)
    rot = 0.5 * (t1 + t2 + t3)[1:] * torquescale
    return jnp.concatenate([trans, rot])


class FetchReach(Env):
    """``FetchReach-v4`` as a Brax ``Env`` on MJX (see the module docstring for the dynamics).

    ``state.pipeline_state`` is the :class:`mujoco.mjx.Data` (on MJX-Warp, ``impl="warp"``,
    its state fields: :class:`WarpData`); ``state.info`` holds
    ``achieved_goal`` (3,), ``desired_goal`` (3,), ``step_count`` () int32, ``terminated``,
    ``truncated`` and ``success`` () bool.
    """

    #: ``"mjx"`` (this class on MJX-JAX), ``"warp"`` (this class with ``impl="warp"``) or
    #: ``"c"`` (:class:`FetchReachC`).
    physics = "mjx"

    def __init__(
        self,
        contacts: str | None = None,
        iterations: int | None = None,
        ls_iterations: int | None = None,
        episode_length: int = EPISODE_LENGTH,
        impl: str | None = None,
        warp_velocities: str = "refresh",
        warp_calls: str = "step",
    ):
        """Build the physics model and the start state.

        Args:
          contacts: ``"reduced"`` (finger–table and base–floor), ``"none"`` or ``"all"`` (see
            :func:`mjx_model_spec`). ``None``: MJX ``"reduced"``; the C engine ``"all"``,
            which there is the unmodified reference model.
          iterations: constraint-solver iterations. ``None``: MJX 4, the C engine the
            reference's 100.
          ls_iterations: line-search iterations. ``None``: MJX 8, the C engine the
            reference's 50.
          episode_length: steps before truncation (reference ``max_episode_steps``: 50).
          impl: MJX implementation, ``"jax"`` (every device, the default) or ``"warp"``
            (NVIDIA GPUs); MJX only.
          warp_velocities: on MJX-Warp, where each physics step's weld ``J̇v`` gets the
            ``cvel`` and ``cdof_dot`` of its own state (:meth:`_warp_velocities`):
            ``"refresh"`` (the default) runs kinematics, ``com_pos`` and ``com_vel`` before
            every substep; ``"carry"`` does so before an env step's first substep only and
            before the others runs ``com_vel`` alone, from the substep's velocities and the
            ``cdof`` that the step before computed (one MJX-Warp call a substep instead of
            three). MJX-Warp only.
          warp_calls: on MJX-Warp, ``"step"`` (the default) runs an env step's 20 substeps,
            their velocity terms as ``warp_velocities`` says, in one MJX-Warp call
            (:func:`envs.mjx_warp.multi_step`: MuJoCo-Warp's ``com_vel`` in place of MJX's
            JAX one, and no stage computed twice); ``"substep"`` makes each substep (and each
            velocity refresh) its own call. MJX-Warp only.
        """
        warp_options = (("warp_calls", warp_calls, WARP_CALLS),
                        ("warp_velocities", warp_velocities, WARP_VELOCITIES))  # fmt: skip
        for name, value, choices in warp_options:  # each choices[0] is the default
            if value not in choices:
                raise ValueError(f"{name} must be one of {choices}, got {value!r}")
            if value != choices[0] and impl != "warp":
                raise ValueError(f"{name}={value!r} is an MJX-Warp option (impl='warp')")
        self.warp_calls, self.warp_velocities = warp_calls, warp_velocities
        for name, value in (("iterations", iterations), ("ls_iterations", ls_iterations)):
            if value is not None and int(value) < 1:
                raise ValueError(f"iterations and ls_iterations must be >= 1, got {name}={value}")
        if contacts is not None and contacts not in CONTACT_CHOICES:
            raise ValueError(f"contacts must be one of {CONTACT_CHOICES}, got {contacts!r}")
        if int(episode_length) < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        self.episode_length = int(episode_length)

        # Start state: the unmodified reference model, plain MuJoCo.
        ref = reference_model()
        ref_data = reference_start_data(ref)
        site = _id(ref, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE)
        # As the reference: site_xpos of the last mj_step (computed before its integration).
        start = {
            "qpos": ref_data.qpos.copy(),
            "qvel": ref_data.qvel.copy(),
            "grip_pos": ref_data.site_xpos[site].copy(),
        }
        self.initial_time = float(ref_data.time)
        mujoco.mj_forward(ref, ref_data)  # the contacts of the start state itself

        mj_model = self._physics_model(ref, ref_data, contacts, iterations, ls_iterations)
        self.mj_model = mj_model
        self._site = _id(mj_model, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE)
        self._gripper = _id(mj_model, mujoco.mjtObj.mjOBJ_BODY, GRIPPER_BODY)
        self._finger_qadr = np.array(
            [
                mj_model.jnt_qposadr[_id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, n)]
                for n in FINGER_JOINTS
            ]
        )
        self._finger_vadr = np.array(
            [
                mj_model.jnt_dofadr[_id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, n)]
                for n in FINGER_JOINTS
            ]
        )
        self._jac_mask = _ancestor_dof_mask(mj_model, int(mj_model.site_bodyid[self._site]))
        self._dt = N_SUBSTEPS * float(mj_model.opt.timestep)
        self.initial_gripper_xpos = start["grip_pos"]
        self.start_qpos = start["qpos"]
        self.start_qvel = start["qvel"]

        # Reset data: mj_resetData, time, start qpos/qvel, mj_forward (the reference's
        # _reset_sim).
        data = mujoco.MjData(mj_model)
        data.time = self.initial_time
        data.qpos[:] = start["qpos"]
        data.qvel[:] = start["qvel"]
        mujoco.mj_forward(mj_model, data)
        self._build_physics(data, impl)
        self._obs0 = jnp.asarray(self._obs_np(data), self._float)

        # Static facts.
        self.goal_dim = 3
        self.goal_low = jnp.asarray(start["grip_pos"] - TARGET_RANGE, jnp.float32)
        self.goal_high = jnp.asarray(start["grip_pos"] + TARGET_RANGE, jnp.float32)
        self.action_low = -jnp.ones(4, jnp.float32)
        self.action_high = jnp.ones(4, jnp.float32)
        self.success_threshold = DISTANCE_THRESHOLD
        self.eval_goals = _grid_goals(self.goal_low, self.goal_high, EVAL_GRID)

    def _physics_model(
        self,
        ref: mujoco.MjModel,
        ref_data: mujoco.MjData,
        contacts: str | None,
        iterations: int | None,
        ls_iterations: int | None,
    ) -> mujoco.MjModel:
        """The MJX model: the edited spec, the reference's weld reset applied to it as well."""
        self.contacts = "reduced" if contacts is None else contacts
        spec = mjx_model_spec(self.contacts, base_floor_points(ref, ref_data))
        mj_model = spec.compile()
        reset_mocap_welds(mj_model)
        mj_model.opt.iterations = 4 if iterations is None else int(iterations)
        mj_model.opt.ls_iterations = 8 if ls_iterations is None else int(ls_iterations)
        return mj_model

    def _build_physics(self, data: mujoco.MjData, impl: str | None) -> None:
        """MJX model and start data on the device."""
        impl = "jax" if impl is None else impl
        if impl not in mujoco_c.IMPL_PHYSICS:
            raise ValueError(f"impl must be one of {tuple(mujoco_c.IMPL_PHYSICS)}, got {impl!r}")
        self.impl = impl
        #: ``"mjx"`` (MJX's JAX implementation) or ``"warp"`` (MJX-Warp).
        self.physics = mujoco_c.IMPL_PHYSICS[impl]
        if impl == "warp":
            self._build_warp(data)
            return
        self.mjx_model = mjx.put_model(self.mj_model, impl=impl)
        self._setup_weld(self.mj_model)
        self._data0 = mjx.put_data(self.mj_model, data, impl=impl)
        self._float = self._data0.qpos.dtype  # float32 unless jax_enable_x64

    def _build_warp(self, data: mujoco.MjData) -> None:
        """MJX-Warp model, buffer sizes (:func:`warp_buffer_sizes`) and start state.

        The solver's iteration caps (``iterations``, ``ls_iterations``) are this task's
        choice, so MuJoCo-Warp's notices that a cap was reached are turned off; its overflow
        notices stay on.
        """
        mujoco_c.require_warp("FetchReach-v4")
        self.mjx_model = put_warp_model(self.mj_model)
        self._setup_weld(self.mj_model)
        #: Contacts (of the shared buffer, per copy) and constraint rows of one copy.
        self._warp_data1, self.warp_ncon, self.warp_njmax = put_warp_data(self.mj_model, data)
        self._data0 = WarpData.of(self._warp_data1)
        self._float = self._data0.qpos.dtype
        # MJX's JAX model and data, for com_vel only (_warp_velocities).
        self._jax_model = mjx.put_model(self.mj_model, impl="jax")
        self._jax_data0 = mjx.put_data(self.mj_model, data, impl="jax")
        self._warp_step = over_copies(self._warp_step_batch)
        self._warp_kinematics = over_copies(self._warp_kinematics_batch)

    def warp_data(self, n: int) -> mjx.Data:
        """MJX-Warp ``mjx.Data`` for a batch of ``n`` copies (:func:`envs.mjx_warp.batch_data`)."""
        return batch_data(self._warp_data1, n, self.warp_ncon)

    def _warp_step_batch(self, n: int, w: WarpData, action: jax.Array):
        """:meth:`step`'s physics for ``n`` copies (leading axis): ``(WarpData, obs)``."""
        shared = self.warp_data(n)

        def one(w: WarpData, a: jax.Array):
            d = self._advance(w.into(shared), a)
            return WarpData.of(d), self._obs(d)

        return jax.vmap(one)(w, action)

    def _warp_kinematics_batch(self, n: int, w: WarpData):
        """Kinematics and ``com_pos`` of ``n`` copies (leading axis): ``(WarpData, obs)``."""
        m, shared = self.mjx_model, self.warp_data(n)

        def one(w: WarpData):
            d = mjx.com_pos(m, mjx.kinematics(m, w.into(shared)))
            return WarpData.of(d), self._obs(d)

        return jax.vmap(one)(w)

    def _setup_weld(self, mj_model: mujoco.MjModel) -> None:
        """Static facts of the single mocap weld, checked against what :func:`weld_jdotv` needs."""
        if mj_model.neq != 1 or int(mj_model.eq_type[0]) != int(mujoco.mjtEq.mjEQ_WELD):
            raise ValueError("FetchReach: expected exactly one weld equality (the mocap weld)")
        if int(mj_model.eq_objtype[0]) != int(mujoco.mjtObj.mjOBJ_BODY):
            raise ValueError("FetchReach: expected a body-body weld")
        if np.any(mj_model.eq_data[0, :6] != 0.0):
            raise ValueError("FetchReach: weld anchors must be zero (reset_mocap_welds)")
        self._weld_body1 = int(mj_model.eq_obj1id[0])
        self._weld_body2 = int(mj_model.eq_obj2id[0])
        self._weld_relquat = jnp.asarray(mj_model.eq_data[0, 6:10])
        self._weld_torquescale = float(mj_model.eq_data[0, 10])
        # MJX orders equality rows first: the weld's six rows are efc rows 0..5.
        self._weld_rows = np.arange(6)

    # --- Brax Env properties -------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        """10: grip pos (3), finger qpos (2), grip velocity·dt (3), finger velocity·dt (2)."""
        return 10

    @property
    def action_size(self) -> int:
        """4: gripper displacement (3, scaled by 0.05 m) and the (blocked) gripper command."""
        return 4

    @property
    def backend(self) -> str:
        """The physics backend, ``"mjx"``, ``"warp"`` or ``"c"``."""
        return self.physics

    @property
    def dt(self) -> float:
        """Seconds per environment step: 20 × 0.002."""
        return self._dt

    # --- maths -----------------------------------------------------------------------------
    def success(self, achieved_goal: jax.Array, goal: jax.Array) -> jax.Array:
        """``‖ag - g‖ < 0.05`` over the last axis (broadcasting over leading axes)."""
        d = jnp.linalg.norm(jnp.asarray(achieved_goal) - jnp.asarray(goal), axis=-1)
        return d < self.success_threshold

    def reward(self, achieved_goal: jax.Array, goal: jax.Array) -> jax.Array:
        """Sparse reward ``-[‖ag - g‖ > 0.05]`` (the reference's ``compute_reward``)."""
        d = jnp.linalg.norm(jnp.asarray(achieved_goal) - jnp.asarray(goal), axis=-1)
        return -(d > self.success_threshold).astype(d.dtype)

    def sample_goal(self, key: jax.Array) -> jax.Array:
        """``g = p_grip,0 + U(-0.15, 0.15)^3`` (the reference's ``_sample_goal``), (3,)."""
        u = jax.random.uniform(key, (3,), minval=-TARGET_RANGE, maxval=TARGET_RANGE)
        return jnp.asarray(self.initial_gripper_xpos, u.dtype) + u

    def _obs_np(self, data: mujoco.MjData) -> np.ndarray:
        """The reference observation from a forwarded plain-MuJoCo ``data`` (float64, (10,))."""
        jacp = np.zeros((3, self.mj_model.nv))
        mujoco.mj_jacSite(self.mj_model, data, jacp, None, self._site)
        return np.concatenate(
            [
                data.site_xpos[self._site],
                data.qpos[self._finger_qadr],
                jacp @ data.qvel * self._dt,
                data.qvel[self._finger_vadr] * self._dt,
            ]
        )

    def _obs(self, d: mjx.Data) -> jax.Array:
        """Observation from MJX data after kinematics and ``com_pos``.

        ``v_grip = Σ_dofs (cdof_lin + cdof_ang × (p_grip - c_root)) qd`` over the dofs that move
        the gripper (``mj_jacSite``), then ``o = [p_grip, q_f, v_grip dt, qd_f dt]``.
        """
        p = d.site_xpos[self._site]
        root = self.mj_model.body_rootid[self.mj_model.site_bodyid[self._site]]
        offset = p - d.subtree_com[root]
        jacp = d.cdof[:, 3:] + jnp.cross(d.cdof[:, :3], offset)  # (nv, 3)
        jacp = jnp.where(self._jac_mask[:, None], jacp, 0.0)
        velp = d.qvel @ jacp
        return jnp.concatenate(
            [p, d.qpos[self._finger_qadr], velp * self._dt, d.qvel[self._finger_vadr] * self._dt]
        )

    def _state(self, d: mjx.Data, obs: jax.Array, goal: jax.Array, step_count: jax.Array) -> State:
        ag = obs[:3]
        truncated = step_count >= self.episode_length
        info = {
            "achieved_goal": ag,
            "desired_goal": goal,
            "step_count": step_count,
            "terminated": jnp.zeros((), bool),
            "truncated": truncated,
            "success": self.success(ag, goal),
        }
        return State(
            pipeline_state=d,
            obs=obs,
            reward=self.reward(ag, goal),
            done=truncated.astype(obs.dtype),
            metrics={},
            info=info,
        )

    # --- contract ----------------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        """Start state with a goal drawn from the reference distribution (reward, done = 0)."""
        goal = self.sample_goal(rng)
        state = self._state(self._data0, self._obs0, goal, jnp.zeros((), jnp.int32))
        zero = jnp.zeros((), self._float)
        return state.replace(reward=zero, done=zero)

    def reset_to(
        self,
        qpos: jax.Array,
        qvel: jax.Array,
        goal: jax.Array,
        qacc_warmstart: jax.Array | None = None,
        step_count: jax.Array | int = 0,
    ) -> State:
        """A state injected from reference (plain MuJoCo) state variables, for parity tests.

        Args:
          qpos: (nq,) joint positions; qvel: (nv,) velocities; goal: (3,) desired goal.
          qacc_warmstart: (nv,) the solver warm start (``data.qacc_warmstart``); zeros if None.
          step_count: the step counter of the injected state.
        """
        m = self.mjx_model
        if self.impl == "warp":
            w = self._data0.replace(
                qpos=jnp.asarray(qpos, self._float),
                qvel=jnp.asarray(qvel, self._float),
                qacc_warmstart=(
                    jnp.zeros_like(self._data0.qacc_warmstart)
                    if qacc_warmstart is None
                    else jnp.asarray(qacc_warmstart, self._float)
                ),
            )
            w, obs = self._warp_kinematics(w)
            goal = jnp.asarray(goal, self._float)
            return self._state(w, obs, goal, jnp.asarray(step_count, jnp.int32))
        d = self._data0.replace(
            qpos=jnp.asarray(qpos, self._float),
            qvel=jnp.asarray(qvel, self._float),
            qacc_warmstart=(
                jnp.zeros_like(self._data0.qacc_warmstart)
                if qacc_warmstart is None
                else jnp.asarray(qacc_warmstart, self._float)
            ),
        )
        d = mjx.com_pos(m, mjx.kinematics(m, d))
        return self._state(
            d, self._obs(d), jnp.asarray(goal, self._float), jnp.asarray(step_count, jnp.int32)
        )

    def reset_to_host(
        self,
        qpos: Any,
        qvel: Any,
        goal: Any,
        qacc_warmstart: Any = None,
        step_count: Any = 0,
    ) -> State:
        """:meth:`reset_to` from NumPy values with leading batch axes (not traced; tests).

        ``qpos`` ``(..., nq)``, ``qvel`` and ``qacc_warmstart`` ``(..., nv)``, ``goal``
        ``(..., 3)``, ``step_count`` broadcast to ``(...)``. MJX holds float32; the C backend
        (:class:`FetchReachC`) keeps float64 values exactly.
        """
        qpos = np.asarray(qpos, np.float64)
        lead = qpos.shape[:-1]
        warm = np.zeros_like(np.asarray(qvel)) if qacc_warmstart is None else qacc_warmstart
        count = np.broadcast_to(np.asarray(step_count, np.int32), lead)
        fn = self.reset_to
        for _ in lead:
            fn = jax.vmap(fn)
        f = self._float
        return fn(
            jnp.asarray(qpos, f),
            jnp.asarray(qvel, f),
            jnp.asarray(goal, f),
            jnp.asarray(warm, f),
            jnp.asarray(count),
        )

    def _physics_step(self, d: mjx.Data) -> mjx.Data:
        """One ``mj_step`` (Euler): MJX's ``forward`` + ``euler`` with the weld ``J̇v`` term.

        The JAX implementation runs MJX's stages one by one and, between velocity and
        acceleration stages, subtracts :func:`weld_jdotv` from the weld rows of ``efc_aref``,
        as MuJoCo's C engine does; MJX-Warp (``impl="warp"``) runs ``mjx.step`` on ``d`` with
        the velocities of its own state (:meth:`_warp_velocities`).
        """
        m = self.mjx_model
        if self.impl == "warp":
            return mjx.step(m, self._warp_velocities(d))
        if self.impl != "jax":
            return mjx.step(m, d)
        with plain_cholesky():  # no LAPACK potrf on the CPU: see envs.mjx_linalg
            d = mjx.fwd_position(m, d)
            d = mjx.fwd_velocity(m, d)
            jdv = weld_jdotv(
                m, d, self._weld_body1, self._weld_body2, self._weld_relquat, self._weld_torquescale
            )
            aref = d._impl.efc_aref.at[self._weld_rows].add(-jdv)
            d = d.replace(_impl=d._impl.replace(efc_aref=aref))
            d = mjx.fwd_actuation(m, d)
            d = mjx.fwd_acceleration(m, d)
            d = mjx.solve(m, d)
            return mjx.euler(m, d)

    def _warp_velocities(self, d: mjx.Data) -> mjx.Data:
        """``d`` after kinematics and ``com_pos``, with ``cvel`` and ``cdof_dot`` of its own
        ``qpos`` and ``qvel`` (MJX's JAX ``com_vel``).

        MuJoCo-Warp's step builds the weld rows' reference acceleration (their ``J̇v`` term)
        in its position stage, from the ``cvel`` and ``cdof_dot`` that ``d`` holds: those of
        the step before (of the start state, right after :func:`over_copies` rebuilt the
        data). The C engine computes them first (``mj_comVel`` before
        ``mj_referenceConstraint``). With stale ones the gripper drifts from the reference by
        about 1e-5 m per env step even without contacts (6e-4 m over an episode).
        """
        m = self.mjx_model
        return self._carried_velocities(mjx.com_pos(m, mjx.kinematics(m, d)))

    def _carried_velocities(self, d: mjx.Data) -> mjx.Data:
        """``d`` with ``cvel`` and ``cdof_dot`` of its ``qvel`` and the ``cdof`` it holds (those
        of the substep before, whose position stage computed them): MJX's JAX ``com_vel``
        alone, no MJX-Warp call (``warp_velocities="carry"``)."""
        v = mjx_com_vel(self._jax_model, self._jax_data0.replace(cdof=d.cdof, qvel=d.qvel))
        return d.replace(cvel=v.cvel, cdof_dot=v.cdof_dot)

    def step(self, state: State, action: jax.Array) -> State:
        """One FetchReach step: mocap update, 20 substeps, finger reset, observation.

        On MJX-Warp the batch's ``mjx.Data`` is rebuilt from the :class:`WarpData` of its
        copies, stepped, and reduced to their :class:`WarpData` again (:func:`over_copies`).
        """
        if self.impl == "warp":
            w, obs = self._warp_step(state.pipeline_state, action)
            step_count = state.info["step_count"] + 1
            return self._state(w, obs, state.info["desired_goal"], step_count)
        d = self._advance(state.pipeline_state, action)
        step_count = state.info["step_count"] + 1
        return self._state(d, self._obs(d), state.info["desired_goal"], step_count)

    def _advance(self, d: mjx.Data, action: jax.Array) -> mjx.Data:
        """The physics of :meth:`step` on one copy's ``mjx.Data``."""
        m = self.mjx_model
        a = jnp.clip(action, -1.0, 1.0)
        # reset_mocap2body_xpos, then the position delta and the fixed rotation.
        mocap_pos = d.xpos[self._gripper] + POS_CTRL_SCALE * a[:3]
        mocap_quat = d.xquat[self._gripper] + jnp.asarray(GRIPPER_ROTATION)
        d = d.replace(mocap_pos=mocap_pos[None], mocap_quat=mocap_quat[None])

        def substep(d_t: mjx.Data, _: Any) -> tuple[mjx.Data, None]:
            return self._physics_step(d_t), None

        if self.impl == "warp" and self.warp_calls == "step":
            d = multi_step(N_SUBSTEPS, self.warp_velocities)(m, d)
        elif self.impl == "warp" and self.warp_velocities == "carry":
            d = self._physics_step(d)  # the first substep refreshes the velocity terms

            def carried(d_t: mjx.Data, _: Any) -> tuple[mjx.Data, None]:
                return mjx.step(m, self._carried_velocities(d_t)), None

            d, _ = jax.lax.scan(carried, d, None, length=N_SUBSTEPS - 1)
        else:
            d, _ = jax.lax.scan(substep, d, None, length=N_SUBSTEPS)
        # _step_callback: blocked gripper, then mj_forward (kinematics is all the obs needs).
        d = d.replace(qpos=d.qpos.at[self._finger_qadr].set(0.0))
        return mjx.com_pos(m, mjx.kinematics(m, d))


def _grid_goals(low: jax.Array, high: jax.Array, n: int) -> jax.Array:
    """(n³, 3) centres of an n×n×n partition of the box ``[low, high]``."""
    frac = (np.arange(n) + 0.5) / n
    axes = [
        np.asarray(low)[i] + frac * (np.asarray(high)[i] - np.asarray(low)[i]) for i in range(3)
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return jnp.asarray(grid, jnp.float32)


class FetchReachC(FetchReach):
    """:class:`FetchReach` on the MuJoCo C engine (float64), inside ``jit`` (``physics="c"``).

    By default the model is the reference's own, unmodified (every contact, Newton with 100
    iterations and 50 line-search iterations): the whole step (action clip, mocap reset and
    update, 20 ``mj_step``, finger reset, kinematics, observation) runs on the host as
    gymnasium-robotics does, for the whole batch, through one batched host callback
    (:func:`envs.mujoco_c.batched_callback`); ``state.pipeline_state`` is a
    :class:`envs.mujoco_c.CData`.
    The reference's ``mj_forward`` after the finger reset is ``mj_kinematics`` +
    ``mj_comPos`` here: everything the observation and the next mocap reset read, computed
    by the same functions.
    """

    physics = "c"

    def _physics_model(self, ref, ref_data, contacts, iterations, ls_iterations):
        """The reference model itself (``contacts`` None or ``"all"``) or the edited spec."""
        self.contacts = "all" if contacts is None else contacts
        if self.contacts == "all":
            mj_model = ref  # reference_start_data already applied reset_mocap_welds to it
        else:
            mj_model = mjx_model_spec(self.contacts, base_floor_points(ref, ref_data)).compile()
            reset_mocap_welds(mj_model)
        if iterations is not None:
            mj_model.opt.iterations = int(iterations)
        if ls_iterations is not None:
            mj_model.opt.ls_iterations = int(ls_iterations)
        return mj_model

    def _build_physics(self, data: mujoco.MjData, impl: str | None) -> None:
        if impl is not None:
            raise ValueError(f"impl={impl!r} is an MJX option; it does not apply to physics='c'")
        self.impl = None
        self.engine = mujoco_c.HostEngine(self.mj_model)
        self._float = jnp.float32
        self._data0 = mujoco_c.CData(
            state=jnp.asarray(mujoco_c.to_bits(self.engine.state_of(data))),
            qpos=jnp.asarray(data.qpos, jnp.float32),
            qvel=jnp.asarray(data.qvel, jnp.float32),
        )

    def _specs(self) -> list[jax.ShapeDtypeStruct]:
        f32, m = jnp.float32, self.mj_model
        return [
            mujoco_c.state_spec(self.engine),
            jax.ShapeDtypeStruct((self.observation_size,), f32),
            jax.ShapeDtypeStruct((m.nq,), f32),
            jax.ShapeDtypeStruct((m.nv,), f32),
        ]

    def _finish(self, d: mujoco.MjData, i: int, states, obs, qpos, qvel) -> None:
        """Kinematics for the observation (and the next mocap reset), outputs of copy ``i``."""
        mujoco.mj_kinematics(self.mj_model, d)
        mujoco.mj_comPos(self.mj_model, d)
        obs[i] = self._obs_np(d)
        self.engine.get_state(d, states[i])
        qpos[i], qvel[i] = d.qpos, d.qvel

    def _outputs(self, b: int, zero: bool = False):
        m, new = self.mj_model, (np.zeros if zero else np.empty)
        return (
            new((b, self.engine.nstate)),
            new((b, self.observation_size)),
            new((b, m.nq)),
            new((b, m.nv)),
        )

    def _host_reset_to(self, qpos: np.ndarray, qvel: np.ndarray, warm: np.ndarray):
        """Host: ``mj_resetData``, the reference's start time, ``qpos``, ``qvel``, warm start."""
        m = self.mj_model
        out = self._outputs(len(qpos))
        with self.engine.datas(len(qpos)) as datas:
            for i, d in enumerate(datas):
                mujoco.mj_resetData(m, d)
                d.time = self.initial_time
                d.qpos[:] = qpos[i]
                d.qvel[:] = qvel[i]
                d.qacc_warmstart[:] = warm[i]
                self._finish(d, i, *out)
        return (mujoco_c.to_bits(out[0]), *out[1:])

    def _host_step(self, bits: np.ndarray, action: np.ndarray, live: np.ndarray | None = None):
        """Host: one ``MujocoFetchEnv.step`` of every copy (float64); with ``live`` (B,) bool
        only of the live copies (the others' outputs are zeros, see :func:`envs.step_where`)."""
        m, eng = self.mj_model, self.engine
        states = mujoco_c.from_bits(bits)
        out = self._outputs(len(states), zero=live is not None)
        act = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        rot = np.asarray(GRIPPER_ROTATION)
        fingers = self._finger_qadr
        rows = mujoco_c.live_rows(len(states), live)

        def one(i: int, d: mujoco.MjData) -> None:
            eng.set_state(d, states[i])
            mujoco.mj_kinematics(m, d)  # the xpos/xquat the reference's last mj_forward left
            d.mocap_pos[0] = d.xpos[self._gripper] + POS_CTRL_SCALE * act[i, :3]
            d.mocap_quat[0] = d.xquat[self._gripper] + rot
            mujoco.mj_step(m, d, nstep=N_SUBSTEPS)
            d.qpos[fingers] = 0.0
            self._finish(d, i, *out)

        with eng.datas(len(rows)) as datas:
            eng.for_each(rows, datas, one)  # copies split over threads (envs.mujoco_c)
        return (mujoco_c.to_bits(out[0]), *out[1:])

    def reset_to(
        self,
        qpos: jax.Array,
        qvel: jax.Array,
        goal: jax.Array,
        qacc_warmstart: jax.Array | None = None,
        step_count: jax.Array | int = 0,
    ) -> State:
        """A state injected from reference state variables (jit-able; values pass as float32).

        Args: as :meth:`FetchReach.reset_to`; :meth:`reset_to_host` keeps float64 exactly.
        """
        f32 = jnp.float32
        qvel = jnp.asarray(qvel, f32)
        warm = jnp.zeros_like(qvel) if qacc_warmstart is None else jnp.asarray(qacc_warmstart, f32)
        bits, obs, q, v = mujoco_c.batched_callback(
            self._host_reset_to, self._specs(), [jnp.asarray(qpos, f32), qvel, warm], [1, 1, 1]
        )
        data = mujoco_c.CData(state=bits, qpos=q, qvel=v)
        return self._state(data, obs, jnp.asarray(goal, f32), jnp.asarray(step_count, jnp.int32))

    def reset_to_host(self, qpos, qvel, goal, qacc_warmstart=None, step_count=0) -> State:
        """:meth:`reset_to` on the host from float64 NumPy values, kept exactly (batch axes)."""
        qpos = np.asarray(qpos, np.float64)
        qvel = np.asarray(qvel, np.float64)
        lead = qpos.shape[:-1]
        warm = np.zeros_like(qvel) if qacc_warmstart is None else np.asarray(qacc_warmstart)
        n = int(np.prod(lead))
        bits, obs, q, v = self._host_reset_to(
            qpos.reshape(n, -1), qvel.reshape(n, -1), np.asarray(warm, np.float64).reshape(n, -1)
        )
        data = mujoco_c.CData(
            state=jnp.asarray(bits.reshape(*lead, -1)),
            qpos=jnp.asarray(q.reshape(*lead, -1), jnp.float32),
            qvel=jnp.asarray(v.reshape(*lead, -1), jnp.float32),
        )
        fn = self._state
        for _ in lead:
            fn = jax.vmap(fn)
        count = jnp.asarray(np.broadcast_to(np.asarray(step_count, np.int32), lead))
        goal = jnp.asarray(np.broadcast_to(goal, (*lead, 3)), jnp.float32)
        return fn(data, jnp.asarray(obs.reshape(*lead, -1), jnp.float32), goal, count)

    def step(self, state: State, action: jax.Array) -> State:
        """One FetchReach step on the MuJoCo C engine (see the class docstring)."""
        bits, obs, q, v = mujoco_c.batched_callback(
            self._host_step,
            self._specs(),
            [state.pipeline_state.state, jnp.asarray(action, jnp.float32)],
            [1, 1],
        )
        return self._stepped(state, bits, obs, q, v)

    def step_live(self, state: State, action: jax.Array, live: jax.Array) -> State:
        """:meth:`step` of the copies where ``live``; the others are not simulated and their
        outputs are unspecified (use through :func:`envs.step_where`)."""
        bits, obs, q, v = mujoco_c.batched_callback(
            self._host_step,
            self._specs(),
            [state.pipeline_state.state, jnp.asarray(action, jnp.float32), live],
            [1, 1, 0],
        )
        return self._stepped(state, bits, obs, q, v)

    def _stepped(self, state: State, bits, obs, q, v) -> State:
        data = mujoco_c.CData(state=bits, qpos=q, qvel=v)
        step_count = state.info["step_count"] + 1
        return self._state(data, obs, state.info["desired_goal"], step_count)


def make_fetch_reach(physics: str = "auto", **opts: Any) -> FetchReach:
    """Factory registered as ``"FetchReach-v4"``; ``opts`` are :class:`FetchReach` arguments.

    ``physics``: ``"mjx"`` (:class:`FetchReach`, MJX's JAX implementation), ``"warp"``
    (:class:`FetchReach` with ``impl="warp"``, MJX-Warp), ``"c"`` (:class:`FetchReachC`, the
    MuJoCo C engine inside ``jit``) or ``"auto"``: C on the CPU; on an accelerator MJX-Warp
    where :func:`envs.mujoco_c.warp_usable` (an NVIDIA GPU with ``warp-lang`` installed), else
    MJX. An ``impl=`` option names its physics (``"jax"``: ``"mjx"``, ``"warp"``: ``"warp"``).
    """
    check_options("FetchReach-v4", FetchReach.__init__, opts, extra=("physics",))
    kind = mujoco_c.resolve_physics("FetchReach-v4", physics, opts.get("impl"))
    if kind == "c":
        return FetchReachC(**opts)
    return FetchReach(**{**opts, "impl": "warp" if kind == "warp" else "jax"})
