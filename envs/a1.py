"""Unitree A1 constants and an MJCF written from the robot's physical parameters.

Masses, inertias, joint origins, axes and limits come from Extreme Parkour's a1.urdf
(shared/reference/extreme_parkour.md §2). Collision geometry is the original's (§2.3): a trunk
box, a box on each thigh and calf, four foot spheres, no self-collision. The cheaper
feet-and-trunk robot of earlier runs (four trunk spheres, legs that pass through the terrain)
stays available as ``FEET_AND_TRUNK``.

The legs are listed FR, FL, RR, RL in the MJCF, which is the Unitree hardware (policy) order, so
MuJoCo's joint order equals the policy order and no permutation is needed anywhere. Everything
that is ordered per joint or per foot (actions, observations, strengths) uses this order.
"""

from __future__ import annotations

import dataclasses

import numpy as np

LEGS = ("FR", "FL", "RR", "RL")
JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in LEGS for part in ("hip", "thigh", "calf"))
FOOT_GEOMS = tuple(f"{leg}_foot" for leg in LEGS)
TRUNK_GEOM = "trunk"
# The feet-and-trunk variant's trunk: four spheres of the box's half-height, which leave the
# middle of the belly (x from 0.024 to 0.176 m) open.
TRUNK_SPHERES = tuple(
    (f"trunk_{i}", (x, y, 0.0))
    for i, (x, y) in enumerate([(-0.033, -0.04), (-0.033, 0.04), (0.233, -0.04), (0.233, 0.04)])
)
TRUNK_SPHERE_RADIUS = 0.057
THIGH_GEOMS = tuple(f"{leg}_thigh" for leg in LEGS)
CALF_GEOMS = tuple(f"{leg}_calf" for leg in LEGS)
# Leg boxes of the URDF in the link frame (half sizes x, y, z), centred 0.1 m down the link.
THIGH_HALF_SIZE = (0.017, 0.01225, 0.1)
CALF_HALF_SIZE = (0.008, 0.008, 0.1)
FLOOR_GEOM = "floor"
TRUNK_BODY = "trunk"

# Default joint angles (targets for action 0), policy order FR, FL, RR, RL x (hip, thigh, calf).
DEFAULT_POSE = np.array(
    [-0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5], dtype=np.float32
)
HIP_RANGE = (-0.802851455917, 0.802851455917)
THIGH_RANGE = (-1.0471975512, 4.18879020479)
CALF_RANGE = (-2.69653369433, -0.916297857297)
JOINT_LOWER = np.array([HIP_RANGE[0], THIGH_RANGE[0], CALF_RANGE[0]] * 4, dtype=np.float32)
JOINT_UPPER = np.array([HIP_RANGE[1], THIGH_RANGE[1], CALF_RANGE[1]] * 4, dtype=np.float32)
TORQUE_LIMITS = np.array([20.0, 30.0, 30.0] * 4, dtype=np.float32)
HIP_INDICES = (0, 3, 6, 9)
SPAWN_HEIGHT_M = 0.42
NOMINAL_MASS_KG = 12.454


@dataclasses.dataclass(frozen=True, kw_only=True)
class RobotConfig:
    """Physics options of the A1 scene.

    Attributes:
        sim_dt: physics step in seconds.
        trunk_shape: "box" (the URDF's 0.38 x 0.194 x 0.114 m box, the default) or "spheres"
            (four spheres of its half-height, the feet-and-trunk variant).
        leg_collisions: the thigh and calf boxes collide with the terrain (the default); off,
            the legs pass through it and only feet and trunk collide.
        trunk_collisions: the trunk collides with the terrain (off only to profile the cost:
            Playground's Go1 rough collides with its feet alone).
        trunk_sphere_radius: radius of the four trunk spheres of trunk_shape="spheres".
        terrain_collider: how the robot's spheres and boxes collide with the terrain:
            "triangles" (envs.hfield_contact: spheres against the surface's triangles, boxes by
            points on their edges and terrain samples inside them, the default) or "mjx"
            (MJX's own prism-by-prism tests, kept to compare against).
        box_lookup: how the triangle collider reads the terrain under a box's edge points:
            "gather" or "onehot" (exact one-hot products; the same contacts).
        max_contacts: keep at most this many robot-terrain contacts per physics step, the
            deepest ones (MJX's max_contact_points; 0 keeps every slot, 4 per geom-terrain
            pair). The solver's cost grows with the slots, and most are inactive:
            benchmarks/contact_profile.py counts the active ones (results/contact_profile.jsonl).
        solver_iterations, ls_iterations: Newton solver budget per physics step; the default
            1 and 5 are Playground's Go1 budget (results/solver_check.jsonl: the drift from an
            8-iteration solve).
        contact_timeconst_s: time constant of the robot-terrain contacts (MuJoCo's solref; its
            default 0.02). The original's PhysX contacts are rigid; MuJoCo's soft ones let a
            light link that its PD presses against an edge sink by the link's unconstrained
            acceleration times about timeconst^2, so the default is the stiffest that MuJoCo
            keeps stable, 2 * sim_dt (tests/envs/test_collision_set.py: a calf on a bar's edge).
        armature: rotor inertia added to each leg joint (0 in the URDF).
        foot_friction: the feet's tangential friction with DR off. A contact takes the
            terrain's friction (the floor has priority), so the env gives the terrain the
            average of this and its own 1.0, as PhysX combined them (§10); DR replaces it by
            the average with the sampled coefficient.
    """

    sim_dt: float = 0.005
    trunk_shape: str = "box"
    leg_collisions: bool = True
    trunk_collisions: bool = True
    trunk_sphere_radius: float = TRUNK_SPHERE_RADIUS
    terrain_collider: str = "triangles"
    box_lookup: str = "gather"
    max_contacts: int = 16
    solver_iterations: int = 1
    ls_iterations: int = 5
    contact_timeconst_s: float = 0.01
    armature: float = 0.0
    foot_friction: float = 1.0

    def validate(self) -> None:
        if not 0.0 < self.sim_dt <= 0.02:
            raise ValueError(f"robot.sim_dt must be in (0, 0.02] s, got {self.sim_dt}")
        if self.trunk_shape not in ("spheres", "box"):
            raise ValueError(
                f"robot.trunk_shape must be 'spheres' or 'box', got {self.trunk_shape!r}"
            )
        if not 0.0 < self.trunk_sphere_radius <= 0.1:
            raise ValueError(
                f"robot.trunk_sphere_radius must be in (0, 0.1] m, got {self.trunk_sphere_radius}"
            )
        if self.terrain_collider not in ("triangles", "mjx"):
            raise ValueError(
                "robot.terrain_collider must be 'triangles' or 'mjx', "
                f"got {self.terrain_collider!r}"
            )
        if self.box_lookup not in ("gather", "onehot"):
            raise ValueError(
                f"robot.box_lookup must be 'gather' or 'onehot', got {self.box_lookup!r}"
            )
        if self.max_contacts < 0:
            raise ValueError(
                f"robot.max_contacts must be >= 0 (0 keeps every slot), got {self.max_contacts}"
            )
        if self.solver_iterations < 1 or self.ls_iterations < 1:
            raise ValueError("robot.solver_iterations and robot.ls_iterations must be >= 1")
        if not self.contact_timeconst_s >= 2 * self.sim_dt:
            raise ValueError(
                "robot.contact_timeconst_s must be >= 2 * robot.sim_dt "
                f"({2 * self.sim_dt} s; MuJoCo is unstable below), got {self.contact_timeconst_s}"
            )
        if self.armature < 0.0 or self.foot_friction <= 0.0:
            raise ValueError("robot.armature must be >= 0 and robot.foot_friction > 0")


# (mass, com, fullinertia ixx iyy izz ixy ixz iyz) per link, from the URDF.
_TRUNK = (
    4.714,
    (0.012728, 0.002186, 0.000515),
    (0.01683993, 0.056579028, 0.064713601, 8.3902e-05, 0.000597679, 2.5134e-05),
)
_HIP = {
    "FR": (
        0.696,
        (-0.003311, -0.000635, 3.1e-05),
        (0.000469246, 0.00080749, 0.000552929, 9.409e-06, -3.42e-07, 4.66e-07),
    ),
    "FL": (
        0.696,
        (-0.003311, 0.000635, 3.1e-05),
        (0.000469246, 0.00080749, 0.000552929, -9.409e-06, -3.42e-07, -4.66e-07),
    ),
    "RR": (
        0.696,
        (0.003311, -0.000635, 3.1e-05),
        (0.000469246, 0.00080749, 0.000552929, -9.409e-06, 3.42e-07, 4.66e-07),
    ),
    "RL": (
        0.696,
        (0.003311, 0.000635, 3.1e-05),
        (0.000469246, 0.00080749, 0.000552929, 9.409e-06, 3.42e-07, -4.66e-07),
    ),
}
_THIGH_RIGHT = (
    1.013,
    (-0.003237, 0.022327, -0.027326),
    (0.005529065, 0.005139339, 0.001367788, -4.825e-06, 0.000343869, -2.2448e-05),
)
_THIGH_LEFT = (
    1.013,
    (-0.003237, -0.022327, -0.027326),
    (0.005529065, 0.005139339, 0.001367788, 4.825e-06, 0.000343869, 2.2448e-05),
)
_CALF = (
    0.166,
    (0.006435, 0.0, -0.107388),
    (0.002997972, 0.003014022, 3.2426e-05, 0.0, -0.000141163, 0.0),
)
_FOOT = (0.06, (0.0, 0.0, 0.0), (9.6e-06, 9.6e-06, 9.6e-06, 0.0, 0.0, 0.0))


def _vec(v) -> str:
    return " ".join(f"{x:.9g}" for x in v)


def _inertial(link) -> str:
    mass, com, inertia = link
    return f'<inertial mass="{mass}" pos="{_vec(com)}" fullinertia="{_vec(inertia)}"/>'


def _leg(leg: str, cfg: RobotConfig) -> str:
    front = leg[0] == "F"
    right = leg[1] == "R"
    hip_pos = (0.183 if front else -0.183, -0.047 if right else 0.047, 0.0)
    thigh_pos = (0.0, -0.08505 if right else 0.08505, 0.0)
    thigh = _THIGH_RIGHT if right else _THIGH_LEFT
    leg_aff = 1 if cfg.leg_collisions else 0
    return f"""
      <body name="{leg}_hip" pos="{_vec(hip_pos)}">
        {_inertial(_HIP[leg])}
        <joint name="{leg}_hip_joint" axis="1 0 0" range="{_vec(HIP_RANGE)}"/>
        <body name="{leg}_thigh" pos="{_vec(thigh_pos)}">
          {_inertial(thigh)}
          <joint name="{leg}_thigh_joint" axis="0 1 0" range="{_vec(THIGH_RANGE)}"/>
          <geom name="{leg}_thigh" type="box" pos="0 0 -0.1" size="{_vec(THIGH_HALF_SIZE)}"
                conaffinity="{leg_aff}"/>
          <body name="{leg}_calf" pos="0 0 -0.2">
            {_inertial(_CALF)}
            <joint name="{leg}_calf_joint" axis="0 1 0" range="{_vec(CALF_RANGE)}"/>
            <geom name="{leg}_calf" type="box" pos="0 0 -0.1" size="{_vec(CALF_HALF_SIZE)}"
                  conaffinity="{leg_aff}"/>
            <body name="{leg}_foot" pos="0 0 -0.2">
              {_inertial(_FOOT)}
              <geom name="{leg}_foot" type="sphere" size="0.02" conaffinity="1"/>
            </body>
          </body>
        </body>
      </body>"""


# The robot of earlier runs: feet and four trunk spheres collide, the legs pass through.
FEET_AND_TRUNK = {"trunk_shape": "spheres", "leg_collisions": False}


def collision_set(cfg: RobotConfig) -> dict[str, str | bool]:
    """Which of the robot's bodies meet the terrain, as result rows record it."""
    return {"trunk_shape": cfg.trunk_shape, "leg_collisions": cfg.leg_collisions}


def trunk_geom_names(cfg: RobotConfig) -> tuple[str, ...]:
    return (TRUNK_GEOM,) if cfg.trunk_shape == "box" else tuple(n for n, _ in TRUNK_SPHERES)


def _trunk_geoms(cfg: RobotConfig) -> str:
    aff = int(cfg.trunk_collisions)
    if cfg.trunk_shape == "box":
        return (
            f'<geom name="{TRUNK_GEOM}" type="box" size="0.19 0.097 0.057" pos="0.1 0 0" '
            f'conaffinity="{aff}"/>'
        )
    return "".join(
        f'<geom name="{n}" type="sphere" size="{cfg.trunk_sphere_radius}" pos="{_vec(p)}" '
        f'conaffinity="{aff}"/>'
        for n, p in TRUNK_SPHERES
    )


def make_xml(cfg: RobotConfig, hfield: dict | None = None) -> str:
    """MJCF of the A1 on a heightfield (or on a plane when `hfield` is None).

    Args:
        cfg: physics options.
        hfield: dict(nrow, ncol, size=(rx, ry, elev, base), pos=(x, y, z)) of the terrain; the
            elevation data are written into the compiled model afterwards.
    Returns:
        The MJCF text.
    """
    if hfield is None:
        floor = (
            f'<geom name="{FLOOR_GEOM}" type="plane" size="0 0 0.05" contype="1" '
            f'conaffinity="0" priority="1" solref="{cfg.contact_timeconst_s} 1"/>'
        )
        asset = ""
    else:
        asset = (
            f'<hfield name="terrain" nrow="{hfield["nrow"]}" ncol="{hfield["ncol"]}" '
            f'size="{_vec(hfield["size"])}"/>'
        )
        floor = (
            f'<geom name="{FLOOR_GEOM}" type="hfield" hfield="terrain" '
            f'pos="{_vec(hfield["pos"])}" contype="1" conaffinity="0" priority="1" '
            f'solref="{cfg.contact_timeconst_s} 1"/>'
        )
    motors = "\n".join(
        f'<motor name="{j}" joint="{j}" ctrlrange="{-t} {t}"/>'
        for j, t in zip(JOINT_NAMES, TORQUE_LIMITS, strict=True)
    )
    legs = "".join(_leg(leg, cfg) for leg in LEGS)
    custom = ""
    if cfg.max_contacts:
        custom = f'<custom><numeric name="max_contact_points" data="{cfg.max_contacts}"/></custom>'
    return f"""
<mujoco model="a1_parkour">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.sim_dt}" iterations="{cfg.solver_iterations}"
          ls_iterations="{cfg.ls_iterations}" integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>
  {custom}
  <default>
    <joint damping="0" armature="{cfg.armature}" frictionloss="0"/>
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.3 0.35 1"/>
  </default>
  <asset>
    <material name="ground" rgba="0.55 0.5 0.45 1"/>
    {asset}
  </asset>
  <worldbody>
    <light pos="0 0 5" dir="0 0 -1" directional="true"/>
    {floor}
    <body name="{TRUNK_BODY}" pos="0 0 {SPAWN_HEIGHT_M}">
      <freejoint name="root"/>
      {_inertial(_TRUNK)}
      {_trunk_geoms(cfg)}
      <camera name="track" mode="trackcom" pos="-1.2 -1.8 0.9"
              xyaxes="0.83 -0.55 0 0.25 0.38 0.89"/>
      {legs}
    </body>
  </worldbody>
  <actuator>
{motors}
  </actuator>
</mujoco>
"""
