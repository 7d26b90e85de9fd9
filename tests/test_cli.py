"""mjx_parkour.config.cli: every entry point's key=value arguments, --help, errors, exit status."""

import dataclasses
import re
from pathlib import Path

import pytest

from mjx_parkour import config, export, plot, render, terrain_picture
from mjx_parkour.config import cli
from mjx_parkour.distill import distill
from mjx_parkour.evaluate import evaluate
from mjx_parkour.train import train


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Args:
    """Arguments of a tool.

    Attributes:
        runs: run directories. The rest of
            the entry is here.
        out: the PNG.
        dry: draw nothing.
    """

    runs: tuple[str, ...]
    out: Path = Path("curves.png")
    dry: bool = False


def test_positional_items_key_values_and_options_that_look_like_argparse():
    args = cli.parse(_Args, ["a", "b", "out=x.png", "dry=true"], positional="runs")
    assert args == _Args(runs=("a", "b"), out=Path("x.png"), dry=True)
    assert cli.parse(_Args, ["runs=a,b"], positional="runs").runs == ("a", "b")
    with pytest.raises(ValueError, match=r"runs= given twice"):
        cli.parse(_Args, ["a", "runs=b"], positional="runs")
    with pytest.raises(ValueError, match=r"'--out' is not .* \(did you mean out=\.\.\.\?\)"):
        cli.parse(_Args, ["a", "--out", "x.png"], positional="runs")
    with pytest.raises(ValueError, match="'a' is not of the form key=value; valid keys: dry, out"):
        cli.parse(_Args, ["a"])


def test_help_lists_each_key_with_type_default_and_doc():
    text = cli.help_text(_Args, "A tool.\n\n  python -m tool RUN_DIR")
    assert text.startswith("A tool.\n\n  python -m tool RUN_DIR\n\nkeys (key=value):")
    rows = [line.split(maxsplit=3) for line in text.splitlines()[5:]]
    assert rows == [
        ["runs", "tuple[str,", "...]", "(required)  run directories"],
        ["out", "Path", "curves.png", "the PNG."],
        ["dry", "bool", "false", "draw nothing."],
    ]
    assert cli.field_docs(_Args)["runs"] == "run directories. The rest of the entry is here."


def test_run_gives_0_for_help_2_for_bad_input_and_the_body_status(capsys):
    calls = []

    def body(args):
        calls.append(args)
        if args.dry:
            raise FileNotFoundError("run directory 'a' does not exist")
        return 0

    assert cli.run(_Args, body, ["--help"], "A tool.") == 0
    assert "  dry   bool  " in capsys.readouterr().out and not calls
    assert cli.run(_Args, body, ["runs=a", "dry=maybe"], "A tool.") == 2
    assert capsys.readouterr().err == "error: dry expects bool, got 'maybe'\n"
    assert cli.run(_Args, body, ["runs=a", "dry=true"], "A tool.") == 2
    assert capsys.readouterr().err == "error: run directory 'a' does not exist\n"
    assert cli.run(_Args, body, ["runs=a"], "A tool.") == 0 and len(calls) == 2


ENTRY_POINTS = [
    (evaluate.main, evaluate.EvaluateArgs),
    (render.main, render.RenderArgs),
    (export.main, export.ExportArgs),
    (plot.main, plot.PlotArgs),
    (terrain_picture.main, terrain_picture.TerrainPictureArgs),
    (train.main, config.TrainArgs),
    (distill.main, config.RunArgs),
]


@pytest.mark.parametrize("main, args_cls", ENTRY_POINTS)
def test_every_entry_point_documents_every_key_and_refuses_unknown_ones(main, args_cls, capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for f in dataclasses.fields(args_cls):
        assert re.search(rf"^  {f.name} +\S", out, re.M), f.name
        assert cli.field_docs(args_cls).get(f.name), f"{args_cls.__name__}.{f.name} has no doc"
    name, argv = dataclasses.fields(args_cls)[-1].name, []
    if main in (train.main, distill.main):  # the config's keys follow, dotted
        assert re.search(r"^  env\.terrain\.num_rows +int +10 ", out, re.M)
        name, argv = "seed", ["config=smoke"]  # a key of the config, which the rest go to
    assert main([*argv, f"{name[:-1]}=1"]) == 2
    assert f"unknown key '{name[:-1]}' (did you mean '{name}'?)" in capsys.readouterr().err


def test_train_and_distill_take_their_run_keys_out_of_the_overrides(tmp_path):
    cfg, args = config.load(["config=smoke", "seed=3", f"run_dir={tmp_path}"])
    assert cfg.seed == 3 and args == config.TrainArgs(config="smoke", run_dir=tmp_path)
    assert args.directory(cfg.runs_dir, cfg.name) == tmp_path
    with pytest.raises(ValueError, match="resume_step expects int | None, got 'x'"):
        config.load(["config=smoke", "resume_step=x"])
    with pytest.raises(ValueError, match="give resume=RUN_DIR or run_dir=DIR, not both"):
        config.load([f"resume={tmp_path}", f"run_dir={tmp_path}"])
    with pytest.raises(ValueError, match="unknown key 'resume_step'"):
        distill.load(["config=distill_depth", "resume_step=2"])


def test_terrain_picture_draws_rocky_fields_and_refuses_bad_sizes(tmp_path, capsys):
    out = tmp_path / "pics" / "rocky.png"
    assert terrain_picture.main([f"out={out}", "rocky=true", "seed=3"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    grid = terrain_picture.build(terrain_picture.TerrainPictureArgs(out=out, rocky=True, cols=2))
    assert grid.heights_m.shape[1] > 2 * grid.cfg.tile_width_px  # two fields side by side
    assert terrain_picture.main([f"out={out}", "rows=0"]) == 2
    assert "error: rows must be >= 1, got 0" in capsys.readouterr().err
