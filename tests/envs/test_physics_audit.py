"""The A1's physics against Extreme Parkour's a1.urdf (shared/reference/extreme_parkour.md).

The URDF's numbers are written out here, apart from envs/a1.py, so that a slip in either shows.
One env is compiled once for the module, on level 0 of the default training grid (40 tiles in a
flat border), and every case is a robot of one vmapped 1 s hold. Free robots stand under the
env's PD control at zero action (the default pose), on the flat border and at each tile's origin.
Pinned robots are put back in their pose every physics step, without gravity and with a trunk
too heavy to move, so that each link is exactly as deep in the ground as placed and the contact
counter sees a known set of bodies.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import a1, env_config, mjx_internal, parkour_env, terrain

LEGS = ("FR", "FL", "RR", "RL")
GRAVITY = 9.81
# §2.2: joint origins (rpy 0) and leg lengths; §2.3: the foot sphere.
HIP_XY_M = (0.183, 0.047)
THIGH_OFFSET_M = 0.08505
LINK_M = 0.2
FOOT_RADIUS_M = 0.02
# §2.3: collision boxes as the URDF gives them: full size, origin in the link frame, rpy.
URDF_BOXES = {
    "trunk": ((0.38, 0.194, 0.114), (0.1, 0.0, 0.0), (0.0, 0.0, 0.0)),
    "thigh": ((0.2, 0.0245, 0.034), (0.0, 0.0, -0.1), (0.0, np.pi / 2, 0.0)),
    "calf": ((0.2, 0.016, 0.016), (0.0, 0.0, -0.1), (0.0, np.pi / 2, 0.0)),
}
# §2.1: mass [kg] and COM [m] of the merged base and of each leg link (hip, thigh, calf, foot).
BASE_INERTIAL = (4.714, (0.012728, 0.002186, 0.000515))
TOTAL_MASS_KG = 12.454
# §3.1: default joint angles, policy order FR, FL, RR, RL x (hip, thigh, calf).
DEFAULT_Q = np.array([-0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5])
KP = 40.0  # §1

HOLD_STEPS = 200  # 1 s of 200 Hz physics steps
SETTLED = slice(120, None)  # the last 0.4 s, after the drop from the spawn height has died out
PENALISED = ("trunk", *a1.THIGH_GEOMS, *a1.CALF_GEOMS)


def _leg_links(leg: str) -> tuple:
    front, right = leg[0] == "F", leg[1] == "R"
    return (
        (0.696, (-0.003311 if front else 0.003311, -0.000635 if right else 0.000635, 3.1e-05)),
        (1.013, (-0.003237, 0.022327 if right else -0.022327, -0.027326)),
        (0.166, (0.006435, 0.0, -0.107388)),
        (0.06, (0.0, 0.0, 0.0)),
    )


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    c = np.cos([r, p, y])
    s = np.sin([r, p, y])
    rz = np.array([[c[2], -s[2], 0.0], [s[2], c[2], 0.0], [0.0, 0.0, 1.0]])
    return rz @ _rot_y(p) @ _rot_x(r)


def leg_frames(leg: str, q, rot=None, pos=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """URDF forward kinematics of one leg: (rotation, origin) of hip, thigh, calf and foot."""
    rot = np.eye(3) if rot is None else rot
    pos = np.zeros(3) if pos is None else pos
    front, right = leg[0] == "F", leg[1] == "R"
    hip = np.array(
        [HIP_XY_M[0] if front else -HIP_XY_M[0], -HIP_XY_M[1] if right else HIP_XY_M[1], 0]
    )
    side = np.array([0.0, -THIGH_OFFSET_M if right else THIGH_OFFSET_M, 0.0])
    down = np.array([0.0, 0.0, -LINK_M])
    r, p = rot @ _rot_x(q[0]), pos + rot @ hip
    frames = [(r, p)]
    p, r = p + r @ side, r @ _rot_y(q[1])
    frames.append((r, p))
    p, r = p + r @ down, r @ _rot_y(q[2])
    frames.append((r, p))
    frames.append((r, p + r @ down))
    return frames


def _foot(leg: str, q, rot=None, pos=None) -> np.ndarray:
    return leg_frames(leg, q, rot, pos)[3][1]


def stance(q: np.ndarray) -> tuple[float, float]:
    """(base height, pitch) that puts the bottoms of all four feet on flat ground at joint angles
    q [12]: the trunk is tilted to the plane of the foot centres, the foot radius below them."""
    feet = np.array([_foot(leg, q[3 * k : 3 * k + 3]) for k, leg in enumerate(LEGS)])
    a = np.c_[np.ones(4), feet[:, :2]]
    c0, cx, cy = np.linalg.lstsq(a, feet[:, 2], rcond=None)[0]  # z = c0 + cx x + cy y
    return FOOT_RADIUS_M - c0 / np.sqrt(1 + cx**2 + cy**2), float(np.arctan(cx))


def _ik(leg: str, target, q, rot, pos) -> np.ndarray:
    q = np.array(q, float)
    for _ in range(30):
        err = _foot(leg, q, rot, pos) - target
        if np.abs(err).max() < 1e-12:
            break
        cols = [
            (_foot(leg, q + h, rot, pos) - _foot(leg, q - h, rot, pos)) / 2e-6
            for h in 1e-6 * np.eye(3)
        ]
        q = q - np.linalg.solve(np.stack(cols, axis=1), err)
    return q


def settled_stance(q0: np.ndarray, kp: float = KP) -> tuple[float, float, np.ndarray]:
    """(base height, pitch, joint angles) of the URDF robot standing on flat ground under PD
    springs kp towards q0 [12]: the feet land where the rigid pose puts them and stick (friction
    1), and the trunk settles where the springs' energy plus gravity's is least."""
    legs = [np.asarray(q0[3 * k : 3 * k + 3], float) for k in range(4)]
    feet = np.array([_foot(leg, q) for leg, q in zip(LEGS, legs, strict=True)])
    pinned = feet.copy()
    pinned[:, 2] = FOOT_RADIUS_M
    qs = [q.copy() for q in legs]

    def energy(base):  # base = (x, z, pitch); joints follow by inverse kinematics
        rot, pos = _rot_y(base[2]), np.array([base[0], 0.0, base[1]])
        u = BASE_INERTIAL[0] * GRAVITY * (pos + rot @ np.array(BASE_INERTIAL[1]))[2]
        for k, leg in enumerate(LEGS):
            qs[k] = _ik(leg, pinned[k], qs[k], rot, pos)
            u += 0.5 * kp * np.sum((qs[k] - legs[k]) ** 2)
            for (mass, com), (r, p) in zip(
                _leg_links(leg), leg_frames(leg, qs[k], rot, pos), strict=True
            ):
                u += mass * GRAVITY * (p + r @ np.array(com))[2]
        return u

    base, h, e = np.array([0.0, FOOT_RADIUS_M - feet[:, 2].min(), 0.0]), 1e-4, 1e-4 * np.eye(3)
    for _ in range(20):  # Newton on finite differences
        grad = [(energy(base + d) - energy(base - d)) / (2 * h) for d in e]
        hess = [
            [
                (
                    energy(base + a + b)
                    - energy(base + a - b)
                    - energy(base - a + b)
                    + energy(base - a - b)
                )
                / (4 * h * h)
                for b in e
            ]
            for a in e
        ]
        step = np.linalg.solve(np.array(hess), np.array(grad))
        base = base - step
        if np.abs(step).max() < 1e-9:
            break
    energy(base)
    return float(base[1]), float(base[2]), np.concatenate(qs)


# Poses of one leg (hip, thigh, calf) for the pinned cases.
FOLDED = (0.0, 2.0, -0.916)  # thigh up and back, calf along it: the leg clear of the ground
KNEEL = (0.0, 0.3, -2.69)  # knee down, calf forward and up: the calf 0.4 mm below the thigh
KNEEL_THIGH = (0.0, 1.0, -2.69)  # the thigh 6 mm below the calf
KNEEL_CALF = (0.0, 0.0, -2.0)  # the calf 7 mm below the thigh
SPLAY = 0.1  # hip roll that tilts a kneeling leg's boxes onto one corner each
FLAT_XY = (-3.5, 0.0)  # tile-frame position of the pinned robots: in the grid's flat border
TRUNK_DEPTH_M = 0.003


def _splayed(pose: tuple) -> tuple:
    """The four legs in `pose`, each rolled SPLAY outwards."""
    return tuple((SPLAY if leg[1] == "L" else -SPLAY, *pose[1:]) for leg in LEGS)


@dataclasses.dataclass(frozen=True)
class Pinned:
    """A robot held with its `ref` geom `depth_m` into the ground; `touching` should count."""

    legs: tuple  # 4 x (hip, thigh, calf)
    ref: str
    depth_m: float
    touching: tuple[str, ...]
    under_trunk: str = ""  # "block": raised ground under the belly; "spike": one raised sample
    xy: tuple[float, float] = FLAT_XY


CASES = {
    "feet": Pinned(tuple(DEFAULT_Q.reshape(4, 3)), "RR_foot", 0.003, ()),
    "base": Pinned((FOLDED,) * 4, "trunk", 0.003, ("trunk",)),
    "two_thighs": Pinned(
        (KNEEL_THIGH, FOLDED, FOLDED, KNEEL_THIGH), "FR_thigh", 0.003, ("FR_thigh", "RL_thigh")
    ),
    "two_calves": Pinned(
        (FOLDED, KNEEL_CALF, KNEEL_CALF, FOLDED), "FL_calf", 0.003, ("FL_calf", "RR_calf")
    ),
    "four_thighs": Pinned((KNEEL_THIGH,) * 4, "FR_thigh", 0.003, a1.THIGH_GEOMS),
    "thighs_calves": Pinned((KNEEL,) * 4, "FR_thigh", 0.003, (*a1.THIGH_GEOMS, *a1.CALF_GEOMS)),
    # Each of the nine on one corner or one terrain sample: nine contact points.
    "all_nine": Pinned(_splayed(KNEEL), "FR_thigh", 0.003, PENALISED, "spike", (-3.5, 1.0)),
    # The nine lying flat: two contact points on each leg box, four on the trunk.
    "all_nine_flat": Pinned((KNEEL,) * 4, "FR_thigh", 0.003, PENALISED, "block", (-3.5, 2.0)),
    # One thigh 1 micrometre in: it touches (dist < 0) with some 0.03 N, below §9's 0.1 N.
    "light_touch": Pinned((KNEEL_THIGH, FOLDED, FOLDED, FOLDED), "FR_thigh", 1e-6, ()),
}


def _robot_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(a1.make_xml(a1.RobotConfig()))


def _lowest_points(m: mujoco.MjModel, qpos: np.ndarray) -> dict[str, float]:
    """Lowest z of each robot geom at qpos (C MuJoCo kinematics)."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    out = {}
    for g in range(m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        if m.geom_bodyid[g] == 0:
            continue
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
            out[name] = d.geom_xpos[g, 2] - m.geom_size[g, 0]
        else:
            world = d.geom_xpos[g] + (corners * m.geom_size[g]) @ d.geom_xmat[g].reshape(3, 3).T
            out[name] = world[:, 2].min()
    return out


def _pinned_qpos(m: mujoco.MjModel, case: Pinned) -> np.ndarray:
    """Tile-frame qpos [19] of a pinned case, its ref geom depth_m into flat ground."""
    q = np.concatenate([np.asarray(leg, float) for leg in case.legs])
    low = _lowest_points(m, np.r_[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, q])[case.ref]
    return np.r_[case.xy, -low - case.depth_m, 1.0, 0.0, 0.0, 0.0, q]


def _grid(m: mujoco.MjModel) -> terrain.TerrainGrid:
    """Level 0 of the default training grid (its 40 tiles as build_grid makes them) with, in
    its flat border, the ground raised under the belly of the cases that ask for it."""
    cfg = dataclasses.replace(terrain.TerrainConfig(), num_rows=1)
    grid = terrain.build_grid(cfg)
    heights = grid.heights_m.copy()
    h, border = cfg.horizontal_scale_m, cfg.border_m
    ix = lambda x: int(round((x + border) / h))  # noqa: E731
    for case in CASES.values():
        if not case.under_trunk:
            continue
        x, y = grid.origins[0, 0, :2] + case.xy
        top = _pinned_qpos(m, case)[2] - URDF_BOXES["trunk"][0][2] / 2 + TRUNK_DEPTH_M
        if case.under_trunk == "spike":  # one sample under the middle of the belly
            heights[ix(x + 0.1), ix(y)] = top
        else:  # flat over x in [-0.05, 0.25], |y| <= 0.05 of the base, 0 a cell further out
            heights[ix(x - 0.05) : ix(x + 0.25) + 1, ix(y - 0.05) : ix(y + 0.05) + 1] = top
    return dataclasses.replace(grid, heights_m=heights)


@pytest.fixture(scope="module")
def held():
    return hold_all()


def hold_all():
    """Every robot of the module held for HOLD_STEPS physics steps in one compiled scan.

    Returns (env, names [B], records [B, T, ...] after each physics step: qpos, contact slot
    dist, robot geom, world force [3], penalised-body count)."""
    # decimation 1: each call of env.physics is one 200 Hz physics step, so that a pinned robot
    # can be put back every step; the free robots run the same steps as ParkourEnv.step does.
    cfg = env_config.EnvConfig(
        num_envs=1,
        terrain=dataclasses.replace(terrain.TerrainConfig(), num_rows=1),
        joint_reset_noise=(0.0, 0.0),
        decimation=1,
    )
    m = _robot_model()
    env = parkour_env.ParkourEnv(cfg, _grid(m))
    names = ["flat", *(f"tile{j}" for j in range(env.num_cols)), *CASES]
    cols = [0] + list(range(env.num_cols)) + [0] * len(CASES)
    # The flat robot is dropped from the spawn height (§3.1) in the flat border; the tile
    # robots start as reset_to puts them (qpos taken after the reset); the pinned ones as placed.
    qpos = np.zeros((len(names), 19), np.float32)
    qpos[0] = np.r_[FLAT_XY, a1.SPAWN_HEIGHT_M, 1.0, 0.0, 0.0, 0.0, a1.DEFAULT_POSE]
    for k, case in enumerate(CASES.values()):
        qpos[1 + env.num_cols + k] = _pinned_qpos(m, case)
    spawn = np.array([n.startswith("tile") for n in names])
    pinned = np.array([n in CASES for n in names])
    targets = np.where(pinned[:, None], qpos[:, 7:], a1.DEFAULT_POSE[None])
    run = jax.jit(jax.vmap(lambda *a: _hold(env, *a)))
    keys = jax.random.split(jax.random.key(0), len(names))
    args = (cols, qpos, spawn, targets, pinned)
    out = run(keys, *map(jnp.asarray, args))
    return env, names, jax.tree.map(np.asarray, out)


def _hold(env: parkour_env.ParkourEnv, key, col, qpos, spawn, target, pinned):
    state = env.reset_to(key, 0, col)
    qpos = jnp.where(spawn, state.data.qpos, qpos)
    data = state.data.replace(qpos=qpos, qvel=jnp.zeros_like(state.data.qvel))
    model = env.model_for(state)
    # A pinned robot starts every step at rest in its placed pose, without gravity and with a
    # trunk too heavy to move, so that each step's contacts and forces are those of the placed
    # depths and a push on one body does not lift the others out.
    heavy = jnp.where(pinned, 1e4, 1.0)
    model = model.replace(
        opt=model.opt.replace(gravity=jnp.where(pinned, 0.0, model.opt.gravity)),
        body_mass=model.body_mass.at[env.trunk_body].multiply(heavy),
        body_inertia=model.body_inertia.at[env.trunk_body].multiply(heavy),
    )

    def physics_step(data, _):
        data = jax.tree.map(
            lambda placed, now: jnp.where(pinned, placed, now),
            data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel)),
            data,
        )
        # With DR off and zero action, ParkourEnv.step runs these steps towards this target.
        data, _ = env.physics(model, data, target, env.cfg.kp, env.cfg.kd)
        c = mjx_internal.contacts(data)
        local = mjx_internal.contact_forces(model, data)
        force = jnp.where((c.dist < 0)[:, None], jnp.einsum("ci,cij->cj", local, c.frame), 0.0)
        count = env._contacts(model, data)["num_collisions"]
        return data, (data.qpos, c.dist, jnp.max(c.geom, axis=1), force, count)

    _, records = jax.lax.scan(physics_step, data, None, length=HOLD_STEPS)
    return records


def _geom_ids(env: parkour_env.ParkourEnv, names) -> np.ndarray:
    return np.array([mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names])


def _collides(m: mujoco.MjModel, a: int, b: int) -> bool:
    """MuJoCo's contype/conaffinity filter for geoms a and b."""
    return bool(
        m.geom_contype[a] & m.geom_conaffinity[b] or m.geom_contype[b] & m.geom_conaffinity[a]
    )


def _touching(env, dist, geom, names) -> np.ndarray:
    """[T] bool: some slot of the named geoms penetrates (dist < 0) at each recorded step."""
    return np.any((dist < 0) & np.isin(geom, _geom_ids(env, names)), axis=-1)


def test_the_leg_boxes_sit_where_the_urdf_puts_them():
    # §2.2 joint origins and axes, §2.3 collision boxes (half sizes, origin, rpy), foot spheres.
    m = _robot_model()
    body = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
    geom = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    unit = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)

    def corners(size, pos, rot):
        return np.sort(np.round(np.asarray(pos) + (unit * size) @ rot.T, 9), axis=0)

    for leg in LEGS:
        front, right = leg[0] == "F", leg[1] == "R"
        hip = (HIP_XY_M[0] if front else -HIP_XY_M[0], -HIP_XY_M[1] if right else HIP_XY_M[1], 0)
        offsets = {"hip": hip, "thigh": (0, -THIGH_OFFSET_M if right else THIGH_OFFSET_M, 0)}
        offsets |= {"calf": (0, 0, -LINK_M), "foot": (0, 0, -LINK_M)}
        for link, offset in offsets.items():
            np.testing.assert_allclose(m.body_pos[body(f"{leg}_{link}")], offset, atol=1e-9)
        for link, axis in (("hip", 0), ("thigh", 1), ("calf", 1)):
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{link}_joint")
            np.testing.assert_array_equal(m.jnt_axis[j], np.eye(3)[axis])
        for link in ("thigh", "calf"):
            g = geom(f"{leg}_{link}")
            assert m.geom_bodyid[g] == body(f"{leg}_{link}")
            assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
            size, pos, rpy = URDF_BOXES[link]
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, m.geom_quat[g])
            ours = corners(m.geom_size[g], m.geom_pos[g], rot.reshape(3, 3))
            np.testing.assert_allclose(
                ours, corners(np.array(size) / 2, pos, _rpy(*rpy)), atol=1e-9
            )
            # The long side runs along the link, from the joint to the next one.
            assert np.ptp(ours[:, 2]) == pytest.approx(LINK_M)
            assert ours[:, 2].max() == pytest.approx(0.0, abs=1e-9)
        g = geom(f"{leg}_foot")
        assert m.geom_bodyid[g] == body(f"{leg}_foot")
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert m.geom_size[g, 0] == pytest.approx(FOOT_RADIUS_M)
        np.testing.assert_allclose(m.geom_pos[g], 0.0, atol=1e-12)
    g = geom("trunk")
    size, pos, rpy = URDF_BOXES["trunk"]
    np.testing.assert_allclose(m.geom_size[g], np.array(size) / 2, atol=1e-12)
    np.testing.assert_allclose(m.geom_pos[g], pos, atol=1e-12)
    np.testing.assert_allclose(m.geom_quat[g], (1, 0, 0, 0), atol=1e-12)
    # §2: 1 trunk box, 8 leg boxes, 4 feet, each colliding with the ground and none with another.
    robot = [g for g in range(m.ngeom) if m.geom_bodyid[g] > 0]
    assert len(robot) == 13
    floor = geom(a1.FLOOR_GEOM)
    assert all(_collides(m, g, floor) for g in robot)
    assert not any(_collides(m, a, b) for a in robot for b in robot)
    assert m.body_mass.sum() == pytest.approx(TOTAL_MASS_KG, abs=1e-6)  # §2.1


@pytest.mark.slow
def test_the_robot_settles_at_the_urdf_standing_height_on_flat_ground(held):
    env, names, (qpos, dist, geom, _, count) = held
    b = names.index("flat")
    # Only the feet touch, through the drop from the spawn height and the settling.
    assert not _touching(env, dist[b], geom[b], PENALISED).any()
    assert not count[b].any()
    settled = qpos[b, SETTLED]
    z = float(settled[-1, 2])
    w, x, y, zq = settled[-1, 3:7]
    pitch = float(np.arcsin(2 * (w * y - zq * x)))
    # The URDF robot under the same PD springs (feet stuck where they land): 0.2857 m, pitch
    # -0.007. Rigid legs at the default angles would stand 0.2988 m high: Kp 40 lets the calves
    # give some 0.1 rad under 30 N a foot, in the original as here.
    z_urdf, pitch_urdf, _ = settled_stance(DEFAULT_Q)
    assert z == pytest.approx(z_urdf, abs=0.01)
    assert pitch == pytest.approx(pitch_urdf, abs=0.01)
    # The kinematics alone: the URDF's links at the joint angles the robot settled at, the foot
    # radius below the feet, give its height to the contacts' give (half a millimetre).
    z_fk, pitch_fk = stance(settled[-1, 7:].astype(np.float64))
    assert z == pytest.approx(z_fk, abs=0.002)
    assert pitch == pytest.approx(pitch_fk, abs=0.005)


def _feet_xy(qpos: np.ndarray) -> np.ndarray:
    """World xy [4, 2] of the foot centres at qpos [19], by the URDF's kinematics."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, qpos[3:7].astype(np.float64))
    base = qpos[:3].astype(np.float64)
    q = qpos[7:].astype(np.float64)
    feet = [_foot(leg, q[3 * k : 3 * k + 3], rot.reshape(3, 3), base) for k, leg in enumerate(LEGS)]
    return np.array(feet)[:, :2]


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="MuJoCo's friction is a soft constraint (MJX has no noslip solver): under the PD's "
    "sideways load the feet creep 2-5 mm in the last 0.4 s of the hold on flat ground (3-6 mm "
    "with 8 solver iterations), and the base keeps sinking, 6 mm more over the next 3.5 s",
)
def test_once_settled_the_feet_stay_where_they_stand(held):
    # The original's PhysX contacts hold a loaded foot by static friction (§1: friction 1).
    _, names, (qpos, *_) = held
    b = names.index("flat")
    start, end = qpos[b, SETTLED][0], qpos[b, SETTLED][-1]
    assert np.all(np.linalg.norm(_feet_xy(end) - _feet_xy(start), axis=1) < 1e-3)


@pytest.mark.slow
def test_held_on_each_level_0_tile_nothing_but_the_feet_touches_once_settled(held):
    env, names, (qpos, dist, geom, _, count) = held
    tiles_ = [k for k, n in enumerate(names) if n.startswith("tile")]
    assert len(tiles_) == 40
    for b in tiles_:
        assert not _touching(env, dist[b, SETTLED], geom[b, SETTLED], PENALISED).any(), names[b]
        assert not count[b, SETTLED].any(), names[b]
        assert np.all(qpos[b, SETTLED, 2] > 0.2), f"{names[b]} fell"


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="robot.solver_iterations=1: landing from the spawn height on rough ground, the one "
    "Newton iteration lets the feet sink up to 23 mm (11 mm the median tile's deepest; 10 mm and "
    "6 mm with 4 iterations), and a calf or thigh touches on 15 of the 40 level-0 tiles, above "
    "0.1 N on 5 (none with 4 iterations)",
)
def test_held_on_each_level_0_tile_nothing_but_the_feet_touches_from_the_spawn(held):
    env, names, (_, dist, geom, _, count) = held
    touched = [
        n
        for b, n in enumerate(names)
        if n.startswith("tile") and _touching(env, dist[b], geom[b], PENALISED).any()
    ]
    assert not touched


@pytest.mark.slow
@pytest.mark.parametrize("case", [c for c in CASES if c != "all_nine_flat"])
def test_penalised_bodies_are_counted_once_each_above_a_tenth_of_a_newton(held, case):
    env, names, (_, dist, geom, force, count) = held
    b = names.index(case)
    touching = CASES[case].touching
    # §9: the base, each thigh and each calf whose contact force exceeds 0.1 N count once,
    # however many contact points they have; the feet never count. Read once the solver's warm
    # start has settled: the first step's single Newton iteration starts from zero.
    dist, geom, force, count = (
        dist[b, SETTLED],
        geom[b, SETTLED],
        force[b, SETTLED],
        count[b, SETTLED],
    )
    assert np.all(count == len(touching))
    for name in touching:
        assert _touching(env, dist, geom, [name]).all(), name
    others = [n for n in PENALISED if n not in touching]
    if case != "light_touch":
        assert not _touching(env, dist, geom, others).any()
    else:  # the thigh touches, with too little force to count
        slots = (dist < 0) & (geom == _geom_ids(env, ["FR_thigh"])[0])  # [T, C]
        assert slots.all(axis=0).any()
        body_force = np.linalg.norm(np.sum(force * slots[..., None], axis=1), axis=-1)  # [T]
        assert np.all((body_force > 0.0) & (body_force < 0.1))


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="robot.max_contacts=16: the nine lying flat make 20 contact points, MJX keeps the "
    "16 deepest and two thighs lose theirs (count 7, and no force on them)",
)
def test_all_nine_bodies_count_however_many_contact_points_they_make(held):
    _, names, (_, _, _, _, count) = held
    assert np.all(count[names.index("all_nine_flat"), SETTLED] == 9)
