"""``rnnplan <command> --help``: every option explained, with its default; the generated configuration
options grouped by section with readable metavars (in this process, no subprocess)."""

import argparse
import dataclasses
import re

import pytest

from planner.config import PRESETS, SyntheticConfig
from sim.cli import CFG, _show, build_parser, config_from_args

PARSER = build_parser()
COMMANDS = next(a for a in PARSER._actions if isinstance(a, argparse._SubParsersAction)).choices


def options(command):
    return [a for a in COMMANDS[command]._actions if a.help is not argparse.SUPPRESS]


def generated(command):
    return [a for a in options(command) if a.dest.startswith(CFG)]


def test_every_option_of_every_command_has_a_help_text():
    missing = [f"{c} {'/'.join(a.option_strings) or a.dest}" for c in COMMANDS for a in options(c)
               if not (a.help or "").strip()]
    assert missing == []


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_help_renders(command):
    text = COMMANDS[command].format_help()  # a stray % in a help string would raise here
    assert "CFG:" not in text and "cfg:" not in text


def test_every_generated_option_says_its_default():
    commands = [c for c in COMMANDS if generated(c)]
    assert {"train", "openloop", "grow"} <= set(commands)
    for c in commands:
        for a in generated(c):
            assert re.search(r"\(default: [^)]+\)$", a.help), (c, a.option_strings, a.help)


def test_generated_options_have_one_group_per_section_with_a_description():
    for c in ("train", "openloop", "grow"):
        parser = COMMANDS[c]
        for group in parser._action_groups:
            dests = [a.dest for a in group._group_actions if a.dest.startswith(CFG)]
            if not dests:
                continue
            assert group.description, (c, group.title)
            assert {d[len(CFG):].rpartition(".")[0] for d in dests} == {group.title}, (c, group.title)
    titles = {g.title for g in COMMANDS["train"]._action_groups}
    assert {"planner.scene", "planner.vehicle", "planner.dynamics", "planner.cost", "planner.model",
            "synthetic", "train"} <= titles


def test_metavars_by_type():
    by_option = {a.option_strings[0]: a.metavar for a in generated("train")}
    assert by_option["--planner.scene.n_points"] == "N"
    assert by_option["--train.lr"] == "X"
    assert by_option["--planner.model.feedback"] == "{true,false}"
    assert by_option["--planner.cost.cte"] == "{midpoint,exact}"
    assert by_option["--train.init"] == "PATH"
    assert set(by_option.values()) <= {"N", "X", "PATH", "A,B,..."} | {m for m in by_option.values() if m[0] == "{"}
    usage = COMMANDS["train"].format_usage()
    assert "[--SECTION.FIELD VALUE]" in usage and "--train.lr" not in usage


def _leaves(cfg, prefix=""):
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            yield from _leaves(v, prefix + f.name + ".")
        else:
            yield prefix + f.name, v


def test_train_defaults_are_the_default_presets_and_name_where_paper_differs():
    helps = {a.dest[len(CFG):]: a.help for a in generated("train")}
    default, paper = dict(_leaves(PRESETS["default"])), dict(_leaves(PRESETS["paper"]))
    differ = 0
    for name, text in helps.items():
        want = f"(default: {_show(default[name])}"
        assert want in text, (name, text)
        if paper[name] != default[name]:
            differ += 1
            assert f"; --preset paper: {_show(paper[name])})" in text, (name, text)
        else:
            assert "--preset paper" not in text, (name, text)
    assert differ >= 5  # lr, epochs, loss, cte, collision radius, ...
    assert "(default: 0.002; --preset paper: 1e-05)" in helps["train.lr"]
    assert helps["train.epochs"].endswith("(default: 40; --preset paper: 500)")
    assert "--preset paper" not in helps["planner.model.hidden"]  # named only where that preset differs
    assert "--preset" in COMMANDS["train"].description


def test_openloop_and_grow_defaults():
    helps = {a.dest[len(CFG):]: a.help for a in generated("openloop")}
    assert helps["synthetic.p_turn"].endswith(f"(default: {_show(SyntheticConfig().p_turn)}; "
                                              f"train --preset default: 0.25)")
    grow = generated("grow")
    assert grow and all(a.help.endswith("(default: the checkpoint's)") for a in grow)


def test_hand_written_options_show_a_default_once():
    text = {a.option_strings[0]: a.help for a in options("openloop")}
    rendered = COMMANDS["openloop"].format_help()
    assert "(default: 1000)" in rendered and "(default: 20261213)" in rendered
    assert text["--checkpoint"].count("default") == 1
    assert "(default: 30)" in COMMANDS["episode"].format_help()  # a float shown as typed, not 30.0


def test_no_history_in_help_texts():
    history = re.compile(r"\bstop \d+|\bissue\b|\bwas:|since stop", re.I)
    found = [f"{c} {a.option_strings}" for c in COMMANDS for a in options(c) if history.search(a.help or "")]
    assert found == []


def test_generated_options_still_parse_into_the_config():
    args = PARSER.parse_args(["train", "--preset", "paper", "--train.lr", "0.01",
                              "--planner.cost.time_weighting", "false", "--planner.scene.n_points", "12"])
    cfg = config_from_args(args)
    assert cfg.preset == "paper" and cfg.train.lr == 0.01 and cfg.train.epochs == 500
    assert cfg.planner.cost.time_weighting is False and cfg.planner.scene.n_points == 12
    args = PARSER.parse_args(["grow", "--checkpoint", "a.pt", "--out", "b.pt", "--planner.model.hypotheses", "3"])
    assert getattr(args, "cfg:planner.model.hypotheses") == 3


def test_the_training_config_stays_readable():
    """Issue 41: at most half of the 117 leaves the training config once had (docs/history.md, "Options
    removed" and "Options fixed as constants"); each leaf but the preset's name and the scene files (--preset,
    --scenes) is a generated train option."""
    leaves = dict(_leaves(PRESETS["default"]))
    assert len(leaves) <= 58
    assert set(leaves) - {"preset", "train.scene_files"} == {a.dest[len(CFG):] for a in generated("train")}
