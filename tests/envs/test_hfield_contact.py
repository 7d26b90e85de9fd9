"""envs.hfield_contact against MJX's own sphere-heightfield collider and against geometry."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import a1, hfield_contact, mjx_internal, parkour_env, wrappers
from tests.conftest import NUM_ENVS, tiny_env_config

NROW, NCOL, N = 30, 40, 12
RADII = (0.02, 0.057, 0.05, 0.03)  # the A1's feet and trunk spheres, and two between


@pytest.fixture(scope="module")
def scene():
    """Spheres over a rough heightfield with a band of 5-cell steps (cells 0.05 m x 0.05 m)."""
    bodies = "".join(
        f'<body pos="0 0 1"><freejoint/><geom type="sphere" size="{RADII[i % 4]}" '
        'contype="1" conaffinity="0"/></body>'
        for i in range(N)
    )
    xml = f"""<mujoco><asset><hfield name="h" nrow="{NROW}" ncol="{NCOL}"
      size="0.975 0.725 0.5 0.1"/></asset><worldbody>
      <geom type="hfield" hfield="h" contype="0" conaffinity="1"/>{bodies}</worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    rng = np.random.default_rng(0)
    data = rng.uniform(0.0, 0.06, (NROW, NCOL))  # 3 cm roughness
    data[:, 20:] += np.where(np.arange(20) % 10 < 5, 0.3, 0.0)  # 15 cm steps
    m.hfield_data[:] = data.ravel()
    mx = mjx.put_model(m, impl="jax")

    def collide(triangles: bool):
        def f(qpos):
            d = mjx.make_data(mx).replace(qpos=qpos)
            with hfield_contact.patched(triangles):
                c = mjx_internal.contacts(mjx.collision(mx, mjx.kinematics(mx, d)))
            return c.dist, c.frame[:, 0], c.geom[:, 1]

        return jax.jit(f)

    return m, collide(False), collide(True)


def _surface_height(m: mujoco.MjModel, x: float, y: float) -> float:
    """Height of the heightfield's triangulated surface at (x, y), as MuJoCo splits cells."""
    sx, sy, sz = m.hfield_size[0, :3]
    data = m.hfield_data.reshape(NROW, NCOL)
    u, v = (x + sx) / (2 * sx) * (NCOL - 1), (y + sy) / (2 * sy) * (NROW - 1)
    c, r = int(u), int(v)
    fu, fv = u - c, v - r
    h00, h10, h01, h11 = data[r, c], data[r, c + 1], data[r + 1, c], data[r + 1, c + 1]
    if fv >= fu:  # triangle (p00, p11, p01)
        h = h00 + fu * (h11 - h01) + fv * (h01 - h00)
    else:  # triangle (p00, p10, p11)
        h = h00 + fu * (h10 - h00) + fv * (h11 - h10)
    return float(h * sz)


def test_deepest_contact_matches_mjx_while_the_centre_is_above_the_surface(scene):
    m, mjx_collide, tri_collide = scene
    rng = np.random.default_rng(1)
    compared, cosines = 0, []
    for _ in range(20):
        qpos = np.zeros(m.nq)
        for i in range(N):
            x, y = rng.uniform(-0.9, 0.9), rng.uniform(-0.65, 0.65)
            r = RADII[i % 4]
            # From 0.9 r deep to 0.5 r clear of the surface under the centre.
            qpos[7 * i : 7 * i + 4] = (
                x,
                y,
                _surface_height(m, x, y) + rng.uniform(0.1, 1.5) * r,
                1,
            )
        d_ref, n_ref, g = (np.asarray(a) for a in mjx_collide(jnp.asarray(qpos)))
        d_tri, n_tri, g_tri = (np.asarray(a) for a in tri_collide(jnp.asarray(qpos)))
        np.testing.assert_array_equal(g, g_tri)  # same slots, same order
        for geom in np.unique(g):
            s = np.flatnonzero(g == geom)
            a, b = s[d_ref[s].argmin()], s[d_tri[s].argmin()]
            if d_ref[a] < 0 or d_tri[b] < 0:
                compared += 1
                assert d_tri[b] == pytest.approx(d_ref[a], abs=1e-5)
                cosines.append(float(n_tri[b] @ n_ref[a]))
    assert compared > 100  # most spheres were touching
    # Normals agree to 1e-5 but where the nearest point is a vertex or edge shared by
    # triangles (ties that MJX's per-prism faces break differently): there within 2.6 degrees.
    cosines = np.array(cosines)
    assert cosines.min() > 0.999
    assert np.mean(cosines > 1 - 1e-5) > 0.98


def test_sphere_on_a_flat_patch_touches_straight_down():
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><asset><hfield name="h" nrow="5" ncol="5" size="1 1 1 0.1"/></asset>'
        '<worldbody><geom type="hfield" hfield="h"/></worldbody></mujoco>'
    )
    m.hfield_data[:] = 0.2
    h = mjx_internal.hfield_info(m, 0)
    for z in (0.23, 0.2 + 0.05, 0.19):  # 2 cm in, just touching, centre 1 cm below
        dist, _, n = hfield_contact.sphere_contacts(h, jnp.array([0.13, -0.21, z]), 0.05, (3, 3))
        assert float(dist.min()) == pytest.approx(z - 0.2 - 0.05, abs=1e-6)
        np.testing.assert_allclose(n[int(dist.argmin())], [0.0, 0.0, 1.0], atol=1e-6)


def test_a_heightfield_smaller_than_the_sphere_block_is_a_clear_error():
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><asset><hfield name="h" nrow="3" ncol="3" size="1 1 1 0.1"/></asset>'
        '<worldbody><geom type="hfield" hfield="h"/></worldbody></mujoco>'
    )
    with pytest.raises(ValueError, match="smaller than a sphere's 4 x 4 block.*'mjx'"):
        hfield_contact.sphere_contacts(mjx_internal.hfield_info(m, 0), jnp.zeros(3), 0.05, (3, 3))


def test_closest_point_on_a_triangle_is_the_nearest_of_dense_samples():
    rng = np.random.default_rng(2)
    tri = rng.normal(size=(64, 3, 3))
    p = rng.normal(size=3) * 2
    q = np.asarray(
        hfield_contact.closest_on_triangles(
            jnp.asarray(p), *map(jnp.asarray, tri.transpose(1, 0, 2))
        )
    )
    u, v = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    for t in range(64):
        a, b, c = tri[t]
        pts = a + u[:, None] * (b - a) + v[:, None] * (c - a)
        best = np.linalg.norm(pts - p, axis=1).min()
        assert np.linalg.norm(q[t] - p) <= best + 1e-6
        assert np.linalg.norm(q[t] - p) >= best - 0.02 * np.linalg.norm(tri[t] - a, axis=1).max()


def test_patch_is_undone_after_the_trace_even_on_error():
    sphere, box = mjx_internal.HFIELD_SPHERE, mjx_internal.HFIELD_BOX
    before = mjx_internal.collider_for(sphere), mjx_internal.collider_for(box)
    with hfield_contact.patched():
        assert mjx_internal.collider_for(sphere) is hfield_contact.hfield_sphere
        assert mjx_internal.collider_for(box) is not before[1]
    with pytest.raises(RuntimeError), hfield_contact.patched():
        raise RuntimeError
    with hfield_contact.patched(False):
        assert mjx_internal.collider_for(sphere) is before[0]
    assert (mjx_internal.collider_for(sphere), mjx_internal.collider_for(box)) == before


def _hold_default_pose(env, state, steps: int = 25):
    """The batched data after `steps` control steps of env's physics at the default pose."""

    def run(s):
        model = env.model_for(s)

        def control(d, _):
            return env.physics(model, d, env.default_pose, env.cfg.kp, env.cfg.kd)[0], None

        return jax.lax.scan(control, s.data, None, length=steps)[0]

    return jax.jit(jax.vmap(run))(state)


@pytest.mark.slow
def test_robot_settles_alike_under_both_colliders(compiled_env):
    """The feet-and-trunk A1 (spheres only: this module's sphere collider against MJX's) dropped
    at its reset pose on the tiny grid's tiles (rough, all five types), held at the default pose
    for 0.5 s: base and feet end where they end under MJX's collider. The boxes have their own
    geometric tests (test_box_contact.py): MJX's prisms give them contacts on inner walls."""
    spheres = dataclasses.replace(compiled_env.env.cfg.robot, **a1.FEET_AND_TRUNK)
    grid = compiled_env.env.grid
    tri_env = parkour_env.ParkourEnv(tiny_env_config(robot=spheres), grid=grid)
    mjx_robot = dataclasses.replace(spheres, terrain_collider="mjx")
    mjx_env = parkour_env.ParkourEnv(tiny_env_config(robot=mjx_robot), grid=grid)
    reset = jax.jit(lambda key: wrappers.reset(tri_env, key, NUM_ENVS, False))
    state = reset(jax.random.key(11))

    a, b = _hold_default_pose(tri_env, state), _hold_default_pose(mjx_env, state)
    assert np.all(np.isfinite(np.asarray(a.qpos)))
    # Secondary contacts differ (see the first test), and the stiff default contacts (2 sim_dt)
    # with one Newton iteration let that grow: bases and feet ended up to 1.3 and 1.5 cm apart
    # after the 0.5 s (6.3 mm under MuJoCo's softer 0.02 s).
    np.testing.assert_allclose(a.qpos[:, :3], b.qpos[:, :3], atol=2e-2)  # base position
    feet = tri_env.foot_geoms
    np.testing.assert_allclose(a.geom_xpos[:, feet], b.geom_xpos[:, feet], atol=2e-2)
    assert a.qpos.shape[0] == NUM_ENVS


@pytest.mark.slow
def test_a_contact_cap_above_the_active_count_changes_nothing(compiled_env):
    """robot.max_contacts keeps the deepest contacts. From robots settled for 0.5 s with every
    slot kept (no more than 12 then active), two more control steps under the default cap (16)
    and a cap of 12 end where they end with all 52 slots, and the feet in contact, read from
    slots whose geoms now move, are the same. (Over the whole settle, summation orders that
    differ with the slot count grow, in the chaos of a drop, to centimetres.)"""
    env = compiled_env.env
    assert env.cfg.robot.max_contacts == env.num_contacts == 16

    def variant(n):
        robot = dataclasses.replace(env.cfg.robot, max_contacts=n)
        return parkour_env.ParkourEnv(tiny_env_config(robot=robot), grid=env.grid)

    full, capped = variant(0), variant(12)
    # 4 slots for each of the 4 feet, the trunk box and the 8 leg boxes.
    assert (full.num_contacts, capped.num_contacts) == (52, 12)
    start = compiled_env.reset(jax.random.key(11))

    def hold(e, from_state, steps):
        # Each env's own template: its contact slots.
        data = jax.vmap(lambda q, v: e._template.replace(qpos=q, qvel=v))(
            from_state.data.qpos, from_state.data.qvel
        )
        d = _hold_default_pose(e, from_state.replace(data=data), steps)
        now = jax.jit(jax.vmap(lambda d: e._contacts(e.model, d)["now"]))(d)
        return d, now, jnp.sum(jax.vmap(mjx_internal.contacts)(d).dist < 0, axis=-1)

    settled, _, active = hold(full, start, 25)
    assert np.all(np.asarray(active) <= 12)  # no cap here drops an active contact
    settled = start.replace(data=settled)
    a, a_now, a_active = hold(full, settled, 2)
    assert np.asarray(a_now).mean() > 0.5  # most feet touch: the contact flags are exercised
    for e in (env, capped):
        b, b_now, b_active = hold(e, settled, 2)
        np.testing.assert_array_equal(a_active, b_active)
        # Summation orders differ with the slot count (and XLA's CPU reductions with the
        # machine's vector width). A dropped active contact would move the robot by centimetres.
        np.testing.assert_allclose(a.qpos, b.qpos, atol=1e-4)
        np.testing.assert_array_equal(a_now, b_now)
