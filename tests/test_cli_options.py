"""Option rules of every command: help without type names, repeats accepted or rejected,
the same defaults for the same names, and shell completion."""

from __future__ import annotations

import json
import re

import pytest
from typer._click import Context
from typer.main import get_command
from typer.testing import CliRunner

from aydiv_cli.cli import app
from aydiv_cli.cli.common import DEFAULT_CACHE_DIR
from aydiv_cli.cli.completion import bare_means_auto

# what typer prints for an option without a metavar: <bool>, <str>, <list[str]>, <int range>
TYPE_LEAK = re.compile(
    r"<(?:bool|str|int|float|path|file|datetime|uuid|choice|list\[[^>]*\]|tuple\[[^>]*\]|"
    r"[a-z]+ range)>"
)


def commands():
    """(path, click command) of every command and group of the app."""
    root = get_command(app)

    def walk(cmd, path):
        yield path, cmd
        for name, sub in getattr(cmd, "commands", {}).items():
            yield from walk(sub, [*path, name])

    return list(walk(root, []))


def options(cmd, path):
    ctx = Context(cmd, info_name=path[-1] if path else "aydiv")
    return [p for p in cmd.get_params(ctx) if p.param_type_name == "option"]


def flat(text: str) -> str:
    """A usage error's words without rich's box (it wraps the message to fit)."""
    return " ".join(re.sub("[│╭╮╰╯─]", " ", text).split())


def invoke(*args, **kw):
    return CliRunner().invoke(app, [str(a) for a in args], prog_name="aydiv", **kw)


def test_every_help_is_free_of_type_names():
    seen = 0
    for path, _ in commands():
        r = invoke(*path, "--help", env={"COLUMNS": "200"})
        assert r.exit_code == 0, (path, r.stderr)
        assert "--help" in r.stdout
        leaks = TYPE_LEAK.findall(r.stdout)
        assert not leaks, (path, leaks)
        seen += 1
    # the app, convert, train, infer, eval, ensemble, ablate, doctor, show, depth (+ train,
    # eval), presets (+ list, show, schema), stages (+ list)
    assert seen == 18


def test_flags_show_no_metavar_and_values_show_one():
    for path, cmd in commands():
        for p in options(cmd, path):
            if p.is_flag:
                assert not (p.metavar or "").strip(), (path, p.opts)
            else:
                assert p.metavar and p.metavar.strip(), (path, p.opts)


def test_a_one_value_option_given_twice_is_a_usage_error():
    r = invoke("train", "--preset", "synth-tiny", "--preset", "synth")
    assert r.exit_code == 2
    assert "--preset was given more than once" in flat(r.stderr)
    r = invoke("eval", "--pred", "a.parquet", "--split", "val", "--split=train")
    assert r.exit_code == 2 and "--split was given more than once" in flat(r.stderr)
    r = invoke("--verify", "fast", "--verify", "off", "presets", "list")
    assert r.exit_code == 2 and "--verify was given more than once" in flat(r.stderr)
    # flags may repeat: twice means once
    r = invoke("presets", "list", "--json", "--json")
    assert r.exit_code == 0 and len(json.loads(r.stdout)["presets"]) == 6


def test_list_options_take_every_repeat():
    repeatable = sorted(
        (" ".join(path), max(p.opts, key=len))
        for path, cmd in commands()
        for p in options(cmd, path)
        if p.multiple
    )
    assert repeatable == [
        ("ablate", "--only"), ("ablate", "--set"), ("convert", "--segments"),
        ("convert", "--set"), ("convert", "--split"), ("depth", "--set"), ("depth", "--split"),
        ("depth eval", "--set"), ("depth train", "--set"), ("ensemble", "--pred"),
        ("ensemble", "--set"), ("eval", "--categories"), ("eval", "--fail-under"),
        ("eval", "--set"), ("infer", "--set"), ("presets show", "--set"), ("show", "--set"),
        ("train", "--set"),
    ]  # fmt: skip
    r = invoke("presets", "show", "synth-tiny", "--set", "train.epochs=3",
               "--set", "train.batch_size=5", "--json")  # fmt: skip
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert (doc["train"]["epochs"], doc["train"]["batch_size"]) == (3, 5)
    r = invoke("ablate", "--preset", "synth-tiny", "--only", "full", "--only", "lidar_only",
               "--dry-run", "--json")  # fmt: skip
    assert r.exit_code == 0, r.stderr
    rows = {row["name"]: row["selected"] for row in json.loads(r.stdout)["rows"]}
    assert rows["full"] and rows["lidar_only"] and sum(rows.values()) == 2


def test_same_option_names_have_the_same_defaults():
    by_name: dict[str, dict[str, object]] = {}
    for path, cmd in commands():
        for p in options(cmd, path):
            by_name.setdefault(max(p.opts, key=len), {})[" ".join(path)] = p.default
    device = by_name["--device"]
    assert set(device) == {"train", "infer", "ablate", "depth", "depth train", "depth eval"}
    assert set(device.values()) == {"auto"}
    # --workers: processes of a pool (convert, depth); the DataLoader's are --loader-workers
    # (train, infer, ablate keep --workers as a hidden, deprecated name of it)
    assert by_name["--loader-workers"] == {"train": None, "infer": None, "ablate": None}
    pool = {k: v for k, v in by_name["--workers"].items() if k in ("convert", "depth")}
    assert pool == {"convert": 1, "depth": 1}
    # --cache-dir: the default cache, or (commands on a run) the run's recorded one
    cache = by_name["--cache-dir"]
    run_cmds = {"train", "infer", "eval"}
    assert {k for k, v in cache.items() if v is None} == run_cmds
    assert {v for k, v in cache.items() if k not in run_cmds} == {DEFAULT_CACHE_DIR}
    for name in ("--json", "--set", "--preset"):
        assert len({repr(v) for v in by_name[name].values()}) <= 2, (name, by_name[name])
    assert set(by_name["--json"].values()) == {False}


def test_old_workers_name_still_works_with_a_deprecation_line():
    r = invoke("train", "--preset", "synth-tiny", "--workers", "x", "--loader-workers", "1")
    assert r.exit_code == 2 and "--loader-workers only" in flat(r.stderr)
    r = invoke("train", "--preset", "synth-tiny", "--loader-workers", "many")
    assert r.exit_code == 2 and "--loader-workers 'many'" in flat(r.stderr)


@pytest.mark.parametrize(
    "shell, marker",
    [
        ("bash", "complete -o default -F _aydiv_completion aydiv"),
        ("zsh", "compdef _aydiv_completion aydiv"),
        ("fish", "complete --command aydiv"),
    ],
)
def test_show_completion_prints_the_shell_script(shell, marker):
    r = invoke("--show-completion", shell)
    assert r.exit_code == 0, r.stderr
    assert marker in r.stdout and "_AYDIV_COMPLETE=complete_" in r.stdout


def test_completion_requests_are_answered():
    env = {"_AYDIV_COMPLETE": "complete_bash", "COMP_WORDS": "aydiv tr", "COMP_CWORD": "1"}
    r = invoke(env=env)
    assert r.exit_code == 0 and r.stdout.split() == ["train"]
    env = {"_AYDIV_COMPLETE": "complete_bash", "COMP_WORDS": "aydiv infer --ru", "COMP_CWORD": "2"}
    r = invoke(env=env)
    assert r.exit_code == 0 and r.stdout.split() == ["--run"]
    r = invoke("--show-completion", "tcsh")
    assert r.exit_code == 2 and "expected one of bash, zsh, fish" in flat(r.stderr)


def test_a_bare_completion_option_means_this_shell():
    assert bare_means_auto(["--show-completion"]) == ["--show-completion", "auto"]
    assert bare_means_auto(["--install-completion"]) == ["--install-completion", "auto"]
    assert bare_means_auto(["--show-completion", "fish"]) == ["--show-completion", "fish"]
    assert bare_means_auto(["train", "--preset", "x"]) == ["train", "--preset", "x"]
