"""The sparse MoE with the importance (diversity) loss off: the report's Table 2 ablation."""

import dataclasses

from configs import moe_sparse
from mjx_parkour import config


def get_config() -> config.TrainConfig:
    cfg = moe_sparse.get_config()
    return dataclasses.replace(
        cfg,
        name="moe_sparse_nodiversity",
        network=dataclasses.replace(cfg.network, importance_coef=0.0, load_coef=0.0),
    )
