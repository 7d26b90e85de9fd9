"""Tiny agents shared by the agents tests, so each parameter structure compiles once a session.

Compiles dominate these tests on a 2-core CPU (a tiny MoE init is several seconds), hence the
caches: one canonical network per actor type owns the params; variants that differ only in
loss or gating settings (top_k, coefficients, eval_action) reuse them.
"""

import functools
import types

import jax
import pytest

from agents import network_config, ppo
from agents import networks as nw
from tests.agents.tiny_agents import SMALL

LAYOUT = network_config.ObsLayout(
    n_proprio=6, n_scan=8, n_priv_explicit=3, n_priv_latent=4, history_len=6
)
ACTIONS = 4
_CANONICAL = {
    "moe": dict(actor="moe", top_k=2, load_coef=0.01),
    "mlp": dict(actor="mlp", init_std=0.7),
}


@functools.cache
def _net(**kwargs) -> nw.Networks:
    return nw.make_networks(network_config.NetworkConfig(**{**SMALL, **kwargs}), LAYOUT, ACTIONS)


def _canonical(actor: str) -> nw.Networks:
    return _net(**_CANONICAL[actor])


def _variant(actor: str, **overrides) -> nw.Networks:
    """The canonical network of ``actor`` with some settings changed (its params still fit)."""
    return _net(**{**_CANONICAL[actor], **overrides})


@functools.cache
def _base_params(actor: str):
    return _canonical(actor).init(jax.random.PRNGKey(0))


def _params(actor: str, gate_noise: str = "linear"):
    """A fresh copy of the canonical params (tests may edit it); drops the noise head if asked."""
    params = jax.tree.map(lambda x: x, _base_params(actor))
    if actor == "moe" and gate_noise != "linear":
        del params["actor"]["gate"]["noise"]
    return params


@functools.cache
def _act(net: nw.Networks):
    return jax.jit(functools.partial(ppo.act, net))


def _obs(key: jax.Array, batch: int = 16) -> jax.Array:
    return jax.random.normal(key, (batch, LAYOUT.obs_size))


@pytest.fixture(scope="session")
def tiny():
    """Namespace: layout, actions, net(**cfg), canonical(actor), variant(actor, **cfg),
    params(actor), act(net), obs()."""
    return types.SimpleNamespace(
        layout=LAYOUT,
        actions=ACTIONS,
        net=_net,
        canonical=_canonical,
        variant=_variant,
        params=_params,
        act=_act,
        obs=_obs,
    )
