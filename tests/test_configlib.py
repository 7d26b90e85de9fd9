"""Tests for mjx_parkour.config.configlib: overrides, config files, argv, JSON round trip."""

import dataclasses
import enum
import os
import re
import textwrap
from pathlib import Path
from typing import Literal

import pytest

from mjx_parkour.config import configlib


class Activation(enum.Enum):
    RELU = "relu"
    ELU = "elu"


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Ppo:
    learning_rate: float = 3e-4
    num_epochs: int = 4
    clip_eps: float = 0.2
    normalize_advantages: bool = True
    max_grad_norm: float | None = 1.0

    def validate(self) -> None:
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Net:
    actor: Literal["mlp", "moe"] = "mlp"
    hidden: tuple[int, ...] = (512, 256, 128)
    top_k: int | None = None
    activation: Activation = Activation.ELU
    pair: tuple[int, float] = (1, 2.0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Train:
    ppo: _Ppo = _Ppo()
    network: _Net = _Net()
    seed: int = 0
    name: str = "run"
    total_env_steps: int = 1000
    log_dir: Path | None = None

    @property
    def steps_per_seed(self) -> int:
        return self.total_env_steps


def test_overrides_nested_tuples_bools_optional_and_literal():
    cfg = _Train()
    out = configlib.apply_overrides(
        cfg,
        [
            "ppo.learning_rate=1e-4",
            "ppo.num_epochs=2",
            "ppo.normalize_advantages=false",
            "ppo.max_grad_norm=None",
            "network.hidden=(64,32)",
            "network.top_k=2",
            "network.actor=moe",
            "network.activation=relu",
            "network.pair=3,0.5",
            "seed=3",
            "name='my run'",
            "total_env_steps=3e8",
            "log_dir=/tmp/x",
        ],
    )
    assert out.ppo == _Ppo(
        learning_rate=1e-4, num_epochs=2, normalize_advantages=False, max_grad_norm=None
    )
    assert out.network == _Net(
        actor="moe", hidden=(64, 32), top_k=2, activation=Activation.RELU, pair=(3, 0.5)
    )
    assert (out.seed, out.name, out.total_env_steps) == (3, "my run", 300_000_000)
    assert out.log_dir == Path("/tmp/x")
    assert cfg == _Train(), "the input config must be unchanged"
    # Other tuple spellings, and back to None.
    for text, want in [("512,256,128", (512, 256, 128)), ("[8]", (8,)), ("(8,)", (8,)), ("()", ())]:
        assert configlib.apply_overrides(cfg, [f"network.hidden={text}"]).network.hidden == want
    assert configlib.apply_overrides(out, ["network.top_k=null"]).network.top_k is None
    assert configlib.apply_overrides(cfg, ["ppo.normalize_advantages=1"]).ppo.normalize_advantages


def test_unknown_key_lists_valid_keys_at_that_level():
    with pytest.raises(ValueError) as e:
        configlib.apply_overrides(_Train(), ["ppo.lerning_rate=1e-4"])
    msg = str(e.value)
    assert "unknown key 'ppo.lerning_rate'" in msg
    assert "did you mean 'ppo.learning_rate'" in msg  # the key as it is written, dotted
    assert "valid keys under 'ppo': clip_eps, learning_rate, max_grad_norm" in msg
    with pytest.raises(ValueError, match="valid keys at the top level: .*network, ppo, seed"):
        configlib.apply_overrides(_Train(), ["sed=1"])
    with pytest.raises(ValueError, match=r"'seed' is not a nested config \(it holds a int\)"):
        configlib.apply_overrides(_Train(), ["seed.x=1"])
    with pytest.raises(ValueError, match="'ppo' is a nested config; set its fields instead"):
        configlib.apply_overrides(_Train(), ["ppo=1"])
    with pytest.raises(ValueError, match="not of the form key=value"):
        configlib.apply_overrides(_Train(), ["seed"])


@pytest.mark.parametrize(
    "item, message",
    [
        ("ppo.num_epochs=2.5", "ppo.num_epochs expects int, got '2.5'"),
        ("ppo.learning_rate=fast", "ppo.learning_rate expects float, got 'fast'"),
        ("ppo.normalize_advantages=maybe", "expects bool, got 'maybe'"),
        ("network.hidden=(64,x)", "network.hidden expects tuple[int, ...], got '(64,x)'"),
        ("network.top_k=two", "network.top_k expects int | None, got 'two'"),
        ("network.actor=transformer", "expects one of 'mlp', 'moe', got 'transformer'"),
        ("network.pair=1,2,3", "network.pair expects tuple[int, float]"),
        ("seed=None", "seed expects int, got 'None'"),
    ],
)
def test_wrong_type_names_field_type_and_value(item, message):
    with pytest.raises(ValueError) as e:
        configlib.apply_overrides(_Train(), [item])
    assert message in str(e.value)


def test_validate_runs_on_nested_dataclasses():
    with pytest.raises(ValueError, match="invalid config at 'ppo': learning_rate must be positive"):
        configlib.apply_overrides(_Train(), ["ppo.learning_rate=-1"])


@pytest.mark.parametrize(
    "item, message",
    [
        ("ppo.learning_rate=inf", "ppo.learning_rate must be a finite number, got inf"),
        ("ppo.clip_eps=nan", "ppo.clip_eps must be a finite number, got nan"),
        ("ppo.max_grad_norm=-inf", "ppo.max_grad_norm must be a finite number, got -inf"),
        ("network.pair=1,inf", r"network.pair\[1\] must be a finite number, got inf"),
    ],
)
def test_non_finite_floats_are_rejected_everywhere(item, message):
    """`x > 0` checks let inf through (a run then diverged with exit 0)."""
    with pytest.raises(ValueError, match=message):
        configlib.apply_overrides(_Train(), [item])


def test_non_finite_floats_in_a_json_config_are_rejected(tmp_path: Path):
    path = tmp_path / "config.json"
    path.write_text('{"ppo": {"learning_rate": NaN}}')  # Python's json reads NaN
    with pytest.raises(ValueError, match="ppo.learning_rate must be a finite number, got nan"):
        configlib.load_json(_Train, path)


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Args:
    checkpoint: str
    seed: int = 0
    out: Path | None = None

    def validate(self) -> None:
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")


def test_from_items_builds_a_flat_dataclass_of_arguments():
    assert configlib.from_items(_Args, ["checkpoint=runs/a", "out=x.jsonl"]) == _Args(
        checkpoint="runs/a", out=Path("x.jsonl")
    )
    assert configlib.from_items(_Args, ["seed=3"], {"checkpoint": "b"}).seed == 3
    for items, message in [
        (["seed=1"], "missing required keys: checkpoint"),
        (["checkpoint=a", "sed=1"], "unknown key 'sed' .*valid keys at the top level: check"),
        (["checkpoint=a", "seed=x"], "seed expects int, got 'x'"),
        (["checkpoint=a", "checkpoint=b"], r"checkpoint= given twice \('a' and 'b'\)"),
        (["checkpoint=a", "seed=-1"], "invalid config at the top level: seed must be >= 0"),
        (["checkpoint"], "'checkpoint' is not of the form key=value"),
    ]:
        with pytest.raises(configlib.ConfigError, match=message):
            configlib.from_items(_Args, items)


def test_split_items_takes_out_the_keys_of_a_dataclass():
    own, rest = configlib.split_items(_Args, ["ppo.learning_rate=1e-4", "seed=3", "out=x", "a=1"])
    assert own == ["seed=3", "out=x"] and rest == ["ppo.learning_rate=1e-4", "a=1"]
    with pytest.raises(configlib.ConfigError, match="'moe_dense' is not of the form key=value"):
        configlib.split_items(_Args, ["moe_dense"])


_CONFIG_FILE = """
import dataclasses

@dataclasses.dataclass(frozen=True, kw_only=True)
class Inner:
    width: int = 4

@dataclasses.dataclass(frozen=True, kw_only=True)
class Outer:
    inner: Inner = Inner()
    label: str = "{label}"

def get_config() -> Outer:
    return Outer(inner=Inner(width=8))
"""


@pytest.fixture
def configs_dir(tmp_path: Path) -> Path:
    d = tmp_path / "configs"
    d.mkdir()
    (d / "__init__.py").write_text("")
    (d / "alpha.py").write_text(textwrap.dedent(_CONFIG_FILE.format(label="alpha")))
    (d / "beta.py").write_text(textwrap.dedent(_CONFIG_FILE.format(label="beta")))
    (d / "no_get_config.py").write_text("X = 1\n")
    return d


def test_load_config_by_name_file_name_and_path(configs_dir: Path, tmp_path: Path):
    cfg = configlib.load_config_file("alpha", configs_dir)
    assert (cfg.label, cfg.inner.width) == ("alpha", 8)
    assert configlib.load_config_file("beta.py", configs_dir).label == "beta"
    outside = tmp_path / "elsewhere.py"
    outside.write_text(textwrap.dedent(_CONFIG_FILE.format(label="outside")))
    assert configlib.load_config_file(str(outside), configs_dir).label == "outside"
    loaded = configlib.load("alpha.py", ["inner.width=16"], configs_dir)
    assert loaded.inner.width == 16


def test_load_config_errors(configs_dir: Path, tmp_path: Path):
    with pytest.raises(ValueError) as e:
        configlib.load_config_file("gamma", configs_dir)
    assert "unknown config 'gamma'" in str(e.value)
    assert "available configs: alpha, beta, no_get_config" in str(e.value)
    with pytest.raises(ValueError, match="does not define a get_config"):
        configlib.load_config_file("no_get_config", configs_dir)
    with pytest.raises(ValueError, match="does not exist"):
        configlib.load_config_file(str(tmp_path / "nope.py"), configs_dir)


@pytest.mark.parametrize(
    "body, message",
    [
        (
            "def get_config():\n    x = 1\n    raise ValueError('num_envs must be > 0')\n",
            r"raising\.py', line 3: get_config\(\) raised ValueError: num_envs must be > 0",
        ),
        ("import no_such_module\n", r"line 1: running it raised ModuleNotFoundError: No module"),
        ("def get_config(:\n", r"line 1: running it raised SyntaxError"),
    ],
)
def test_a_config_file_that_raises_is_named(configs_dir: Path, body, message):
    """Before, the traceback was raw, and a ValueError from the file printed as if it were ours."""
    (configs_dir / "raising.py").write_text(body)
    with pytest.raises(configlib.ConfigError, match=message):
        configlib.load_config_file("raising", configs_dir)


def test_json_round_trip(tmp_path: Path):
    cfg = configlib.apply_overrides(
        _Train(),
        ["network.hidden=(7,)", "network.top_k=3", "ppo.max_grad_norm=None", "log_dir=/a/b"],
    )
    path = tmp_path / "run" / "config.json"
    configlib.save_json(cfg, path)
    assert configlib.load_json(_Train, path) == cfg
    umask = os.umask(0o022)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # as open() makes the run's other files
    assert [p.name for p in path.parent.iterdir()] == ["config.json"]  # no temporary file left
    (tmp_path / "file").write_text("")
    with pytest.raises(OSError, match="^could not write '.*/file/config.json': File exists$"):
        configlib.save_json(cfg, tmp_path / "file" / "config.json")
    d = configlib.to_dict(cfg)
    assert d["network"]["hidden"] == [7] and d["ppo"]["max_grad_norm"] is None
    assert "steps_per_seed" not in d
    # Older files without newer fields take the defaults; unknown keys are an error.
    del d["seed"]
    assert configlib.from_dict(_Train, d).seed == 0
    d["ppo"]["gama"] = 0.9
    with pytest.raises(ValueError, match="unknown key 'ppo.gama'"):
        configlib.from_dict(_Train, d)
    with pytest.raises(ValueError, match=re.escape("network.top_k expects int | None, got 'x'")):
        configlib.from_dict(_Train, {"network": {"top_k": "x"}})
