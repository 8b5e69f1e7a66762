"""Every numeric option of every ``s2r`` sub-command refuses NaN, infinity and values outside its range (issue 27).

The test walks :func:`posemodels.commands.build_parser`, so an option added later with a bare ``type=float``
fails here until it gets a :mod:`synth.cli_types` checker.
"""

from __future__ import annotations

import argparse

import pytest

from posemodels.commands import build_parser, main
from synth import cli_types

# Options whose range legitimately includes -1: a --fail-under threshold compares with any score (seeds, counts,
# fractions, tolerances and rates are all >= 0). An option listed here must still refuse NaN and infinity.
NEGATIVE_ALLOWED = {(f"evaluate {p}", "--fail-under") for p in ("bop", "add", "nocs", "detection2d")}


def _numeric_options() -> list[tuple[tuple[str, ...], argparse.ArgumentParser, argparse.Action]]:
    """(sub-command path, its parser, the action) of every option or positional that converts to a number."""
    found = []

    def walk(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, (*path, name))
            elif action.type in (int, float) or isinstance(action.type, cli_types._Checked) or (
                    getattr(action.type, "__name__", "") == "KEY=VALUE"):
                found.append((path, parser, action))

    walk(build_parser(), ())
    return found


OPTIONS = _numeric_options()


def _argv(path: tuple[str, ...], parser: argparse.ArgumentParser, action: argparse.Action, value: str) -> list[str]:
    """A command line of ``path`` with placeholders for its required arguments and ``value`` for ``action``."""
    argv = list(path)
    for a in parser._actions:
        if a is action or isinstance(a, argparse._SubParsersAction):
            continue
        if not a.option_strings and a.nargs is None:
            argv.append(next(iter(a.choices)) if a.choices else "x")
        elif a.option_strings and a.required:
            argv += [a.option_strings[0], "x"]
    return [*argv, f"{action.option_strings[0]}={value}"]  # "=": argparse takes a bare -1 for an option


def _id(item) -> str:
    path, _, action = item
    return " ".join(path) + " " + action.option_strings[0]


def test_the_walk_finds_the_options_of_every_provider():
    names = {_id(o) for o in OPTIONS}
    assert {"evaluate add --fraction", "train --lr", "train --threads", "train --val-max", "predict --threads",
            "generate --workers", "validate --sample", "study --n-boot", "demo --train-scenes", "gap --max-frames",
            "label --epsilon-mm", "calibrate-sensor --seed", "evaluate bop --fail-under",
            "train --object-weight"} <= names
    assert len(OPTIONS) >= 40


@pytest.mark.parametrize("item", OPTIONS, ids=_id)
def test_no_bare_int_or_float(item):
    _, _, action = item
    assert action.type not in (int, float), "use a synth.cli_types checker: it refuses nan, inf and out-of-range"


@pytest.mark.parametrize("item", OPTIONS, ids=_id)
def test_the_default_is_allowed(item):
    _, _, action = item
    if action.default not in (None, []) and isinstance(action.type, cli_types._Checked):
        assert action.type(str(action.default)) == action.default


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "-1", "1e400", "one"])
@pytest.mark.parametrize("item", OPTIONS, ids=_id)
def test_bad_numbers_exit_2_naming_the_option_and_value(item, bad, capsys):
    path, parser, action = item
    option = action.option_strings[0]
    if bad == "-1" and (" ".join(path), option) in NEGATIVE_ALLOWED:
        pytest.skip("this option's range includes -1")
    value = bad if getattr(action.type, "__name__", "") != "KEY=VALUE" else f"1={bad}"
    with pytest.raises(SystemExit) as e:
        main(_argv(path, parser, action, value))
    assert e.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"s2r {' '.join(path)}: error: argument {option}"), last
    assert repr(value) in last or repr(bad) in last, last
    assert "allowed:" in last or "expected" in last, last


def test_message_says_what_is_allowed(capsys):
    with pytest.raises(SystemExit):
        main(["evaluate", "add", "d", "r.csv", "--out", "o", "--fraction", "nan"])
    err = capsys.readouterr().err
    assert "s2r evaluate add: error: argument --fraction: 'nan' is not allowed; allowed: a number in (0.0, 1.0]" in err


def test_threads_0_is_refused_before_torch_sees_it(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "g2l", "--data", "d", "--out", "o", "--threads", "0"])
    assert e.value.code == 2
    assert "argument --threads: '0' is out of range; allowed: an integer in [1, 4096]" in capsys.readouterr().err


def test_good_values_parse():
    args = build_parser().parse_args(["evaluate", "add", "d", "r.csv", "--out", "o", "--fraction", "0.05",
                                      "--fail-under", "add_s=0.5"])
    assert args.fraction == 0.05 and args.fail_under == ["add_s=0.5"]
    args = build_parser().parse_args(["train", "g2l", "--data", "d", "--out", "o", "--lr", "1e-4", "--threads", "2",
                                      "--object-weight", "9=2.5", "--seed", "0"])
    assert (args.lr, args.threads, args.object_weight, args.seed) == (1e-4, 2, ["9=2.5"], 0)


@pytest.mark.parametrize(("key", "value"), [("val_max", 0), ("val_max", -3), ("workers", -1), ("threads", 0),
                                            ("lr", float("inf")), ("lr", float("nan"))])
def test_train_config_refuses_what_the_options_refuse(key, value):
    # the library entry point: val_max=0 ended in numpy's "need at least one array to concatenate"
    from posemodels.train import TrainConfig
    from synth.errors import UserError

    with pytest.raises(UserError, match=rf"^{key}={value!r}: need"):
        TrainConfig(**{key: value})


def test_key_value_options_read_yaml_with_the_config_limits(tmp_path, capsys):
    # --set/--data-set/--icp-set/--voting values were yaml.safe_load'ed: an alias bomb or 20,000 brackets got through
    bomb = "{a: &a [x,x,x,x,x,x,x,x,x,x], " + ", ".join(
        f"b{i}: &b{i} [" + ",".join([f"*{'a' if i == 0 else f'b{i - 1}'}"] * 10) + "]" for i in range(6)) + "}"
    code = main(["train", "g2l", "--data", str(tmp_path), "--out", str(tmp_path / "run"), "--set", f"width={bomb}"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("s2r train: error: --set 'width=") and "expands to more than" in err
    code = main(["train", "g2l", "--data", str(tmp_path), "--out", str(tmp_path / "run"),
                 "--data-set", "num_points=" + "[" * 20_000 + "]" * 20_000])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--data-set 'num_points=[[[[" in err and "nests more than" in err and len(err) < 300
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("key", ["tau", "epsilon", "refine_radius"])
def test_voting_settings_refuse_infinity(key):
    # --voting tau=.inf passed VotingParams' comparisons (inf > 0)
    from posemodels.voting import VotingParams
    from synth.errors import UserError

    with pytest.raises(UserError, match=rf"voting parameter {key}=inf is invalid"):
        VotingParams(**{key: float("inf")})


@pytest.mark.parametrize("lr", [float("nan"), float("inf")])
def test_detector_training_refuses_a_non_finite_lr(tmp_path, lr):
    # train detector --set lr=.nan passed 'lr <= 0'
    from posemodels.detector import train_detector
    from synth.errors import UserError

    with pytest.raises(UserError, match=r"lr a finite number > 0; got 30, 8, (nan|inf)"):
        train_detector(tmp_path / "data", "train", tmp_path / "run", lr=lr, progress=False)
    assert not (tmp_path / "run").exists()
