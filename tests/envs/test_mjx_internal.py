"""Canary for what envs/mjx_internal.py takes from MJX's private modules: if the pinned MJX
changes any of it, one of these fails, naming the piece."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import a1, mjx_internal


def _scene(nrow=6, ncol=7):
    xml = f"""<mujoco><asset><hfield name="h" nrow="{nrow}" ncol="{ncol}" size="0.15 0.125 1 0.1"/>
      </asset><worldbody><geom type="hfield" hfield="h" contype="1" conaffinity="0"/>
      <body pos="0 0 0.02"><freejoint/><geom type="sphere" size="0.03" mass="1" contype="0"
      conaffinity="1"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    m.hfield_data[:] = 0.0
    return m


def test_the_pinned_version_is_the_installed_one():
    import importlib.metadata

    assert importlib.metadata.version("mujoco-mjx").startswith(mjx_internal.PINNED_MJX + ".")


def test_contact_slots_have_the_fields_and_shapes_used():
    m = _scene()
    mx = mjx.put_model(m, impl="jax")
    d = mjx.forward(mx, mjx.make_data(mx))
    c = mjx_internal.contacts(d)
    n = mjx_internal.num_contact_slots(d)
    assert n == 4  # MJX gives a sphere-heightfield pair 4 slots
    assert c.dist.shape == (n,) and c.geom.shape == (n, 2)
    assert c.pos.shape == (n, 3) and c.frame.shape == (n, 3, 3)
    assert np.asarray(c.geom).max(axis=1).tolist() == [1] * n  # the sphere, the hfield is 0
    # The sphere's centre is 2 cm up with a 3 cm radius: 1 cm in, pushed straight up.
    k = int(np.argmin(np.asarray(c.dist)))
    assert float(c.dist[k]) == pytest.approx(-0.01, abs=1e-6)
    np.testing.assert_allclose(c.frame[k, 0], [0.0, 0.0, 1.0], atol=1e-6)


def test_contact_forces_hold_a_resting_sphere_up():
    m = _scene()
    mx = mjx.put_model(m, impl="jax")
    d = mjx.make_data(mx).replace(qpos=jnp.array([0.0, 0.0, 0.03, 1.0, 0.0, 0.0, 0.0]))

    def settle(d, _):
        return mjx.step(mx, d), None

    d = jax.jit(lambda d: jax.lax.scan(settle, d, None, length=400)[0])(d)
    d = jax.jit(mjx.forward)(mx, d)
    force = mjx_internal.contact_forces(mx, d)  # contact frame, the normal first
    assert force.shape == (4, 3)
    active = np.asarray(mjx_internal.contacts(d).dist) < 0
    np.testing.assert_allclose(np.asarray(force)[active, 0].sum(), 9.81, rtol=0.02)


def test_collider_helpers_behave_as_the_colliders_expect():
    m = _scene()
    h = mjx_internal.hfield_info(m, 0)
    assert h.data.shape == (m.hfield_ncol[0], m.hfield_nrow[0])  # data[column, row]
    np.testing.assert_allclose(h.size, m.hfield_size[0])
    n = jnp.array([0.6, 0.0, 0.8])
    np.testing.assert_allclose(mjx_internal.make_frame(n)[0], n, atol=1e-6)
    pos = jnp.array([[0.0, 0.0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.5, 0.5, 0]])
    idx = mjx_internal.manifold_points(pos, jnp.ones(5, bool), jnp.array([0.0, 0.0, 1.0]))
    assert sorted(np.asarray(idx).tolist()) == [0, 1, 2, 3]  # the four corners, not the middle

    def fn(hfield, geom, subgrid_size):
        return jnp.zeros(2), jnp.zeros((2, 3)), jnp.zeros((2, 3, 3))

    assert mjx_internal.collider(ncon=2)(fn).ncon == 2


def test_pair_groups_are_the_groups_mjx_compiles():
    hf = {"nrow": 40, "ncol": 50, "size": (1.225, 0.975, 1, 1), "pos": (0, 0, 0)}
    m = mujoco.MjModel.from_xml_string(a1.make_xml(a1.RobotConfig(max_contacts=0), hf))
    groups = mjx_internal.hfield_pair_groups(m)
    boxes = {k: v for k, v in groups.items() if k[0] == mjx_internal.HFIELD_BOX}
    spheres = {k: v for k, v in groups.items() if k[0] == mjx_internal.HFIELD_SPHERE}
    assert [len(v) for v in boxes.values()] in ([1, 8], [8, 1])  # the trunk apart from the legs
    assert sum(len(v) for v in spheres.values()) == 4  # the feet
    # Every pair has 4 slots: what make_data allocates when no cap is set.
    slots = mjx_internal.num_contact_slots(mjx.make_data(m, impl="jax"))
    assert slots == 4 * sum(len(v) for v in groups.values()) == 52


def test_another_mjx_version_is_refused_at_import(monkeypatch):
    import importlib
    import importlib.metadata

    real = importlib.metadata.version
    monkeypatch.setattr(
        importlib.metadata, "version", lambda name: "3.18.1" if name == "mujoco-mjx" else real(name)
    )
    with pytest.raises(ImportError, match=r"mujoco-mjx 3.18.1 is installed.*mujoco-mjx==3.17.0"):
        importlib.reload(mjx_internal)
    monkeypatch.undo()
    importlib.reload(mjx_internal)


def test_warp_overflow_warnings_go_off_and_nothing_else_changes():
    pytest.importorskip("warp", reason="MuJoCo Warp needs warp-lang (the GPU call installs it)")
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><option iterations="1"/><worldbody><body><freejoint/><geom size=".1"/>'
        "</body></worldbody></mujoco>"
    )
    model = mjx.put_model(m, impl="warp")
    quiet = mjx_internal.warp_overflow_warnings_off(model)
    assert model.opt._impl.warn_overflow != 0 and quiet.opt._impl.warn_overflow == 0
    assert quiet.opt._impl.replace(warn_overflow=1) == model.opt._impl.replace(warn_overflow=1)
    assert quiet.opt.iterations == model.opt.iterations == 1
