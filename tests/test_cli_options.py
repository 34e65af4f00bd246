"""The command line's options come from the settings: the defaults and choices its help states
are the config's, ``--set`` reaches any setting, and every command takes -q, -v and --json."""

from __future__ import annotations

import argparse
import json

import pytest
from rangefuse import cli
from rangefuse.commands import fuse as fuse_cmd
from rangefuse.commands import segment as segment_cmd
from rangefuse.commands._settings import setting_overrides
from rangefuse.errors import InvalidInputError
from rangefuse.fusion import FusionConfig
from rangefuse.segmentation import SegmentationConfig


def _subparser(name: str) -> argparse.ArgumentParser:
    parser = cli.build_parser()
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)][0]
    return subs.choices[name]


def _lookup(cfg, key):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


@pytest.mark.parametrize(
    "command, cls, rows",
    [
        ("fuse", FusionConfig, fuse_cmd.PIPELINE_OPTIONS + fuse_cmd.INPUT_OPTIONS),
        ("demo", FusionConfig, fuse_cmd.PIPELINE_OPTIONS),
        ("segment", SegmentationConfig, segment_cmd.SETTING_OPTIONS),
    ],
)
def test_help_states_the_configs_defaults_and_choices(command, cls, rows):
    sub = _subparser(command)
    actions = {s: a for a in sub._actions for s in a.option_strings}
    cfg = cls()
    for row in rows:
        action = actions[row.flag]
        default = _lookup(cfg, row.key)
        if isinstance(default, bool):
            shown = "on" if default else "off"
        else:
            shown = "unset" if default is None else str(default)
        assert f"default {shown}" in action.help, (row.flag, action.help)
        assert action.dest == "setting:" + row.key
        if action.nargs != 0:  # an option with a value: the setting's choices, if it has any
            want = _field(cfg, row.key).metadata.get("choices")
            assert action.choices == (None if want is None else tuple(want)), row.flag


def _field(cfg, key):
    import dataclasses

    *parents, leaf = key.split(".")
    for part in parents:
        cfg = getattr(cfg, part)
    return {f.name: f for f in dataclasses.fields(cfg)}[leaf]


def test_options_and_set_become_validated_overrides():
    sub = _subparser("fuse")
    base = ["--kinect", "k.ply", "--laser", "l.ply", "--out", "o"]
    args = sub.parse_args(base + ["--max-edge-length", "0.01", "--obj", "--set",
                                  "align.robust=huber", "--set", "align.voxel_sizes_m=[0.03, 0.01]",
                                  "--set", "surface.max_edge_length_m=0.5"])  # fmt: skip
    over = setting_overrides(args)
    # the option wins over --set for the same key
    assert over == {"surface.max_edge_length_m": 0.01, "output.obj": True,
                    "align.robust": "huber", "align.voxel_sizes_m": [0.03, 0.01]}  # fmt: skip
    cfg = fuse_cmd.config_from_args(args)
    assert cfg.surface.max_edge_length_m == 0.01 and cfg.align.robust == "huber"
    assert cfg.align.voxel_sizes_m == [0.03, 0.01] and cfg.output.obj is True
    # nothing given: the config's own defaults
    assert fuse_cmd.config_from_args(sub.parse_args(base)) == FusionConfig()
    for bad, words in (("align.robust=cauchy", "align.robust"), ("align.nope=1", "align.nope"),
                       ("nope.key=1", "nope"), ("surface", "KEY=VALUE")):  # fmt: skip
        with pytest.raises(InvalidInputError, match=words.replace(".", r"\.")):
            fuse_cmd.config_from_args(sub.parse_args(base + ["--set", bad]))


@pytest.mark.parametrize("command", ["demo", "fuse", "coreg", "evaluate", "segment",
                                     "dump-config"])  # fmt: skip
def test_every_command_takes_quiet_verbose_json(command):
    sub = _subparser(command)
    flags = {s for a in sub._actions for s in a.option_strings}
    assert {"-q", "--quiet", "-v", "--verbose", "--json"} <= flags


def test_top_level_help_is_short(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert len(out.splitlines()) < 40 and "rangefuse COMMAND --help" in out


def test_dump_config_json_is_the_defaults(capsys):
    assert cli.main(["dump-config", "fuse", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert FusionConfig.from_dict(data) == FusionConfig()
    assert data["surface"]["max_edge_length_m"] == FusionConfig().surface.max_edge_length_m


def test_a_list_setting_takes_its_values_as_one_option():
    from rangefuse.commands._settings import Option, add_setting_options

    p = argparse.ArgumentParser()
    add_setting_options(p, FusionConfig, [Option("--voxels", "align.voxel_sizes_m", "M",
                                                 nargs=2, type=float)])  # fmt: skip
    over = setting_overrides(p.parse_args(["--voxels", "0.03", "0.01"]))
    assert FusionConfig().replace(**over).align.voxel_sizes_m == [0.03, 0.01]
    assert "default [0.02, 0.008]" in " ".join(p.format_help().split())
