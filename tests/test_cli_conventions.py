"""Command-line conventions: help text, defaults, progress without a terminal, shrinking studies."""

from __future__ import annotations

import io
import re
from pathlib import Path

import pytest

import aeframe.cli
from aeframe.core.errors import InputError
from aeframe.core.progress import Progress
from aeframe.studies.spec import apply_overrides, load_spec

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _help(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit):
        aeframe.cli.main([*argv, "--help"])
    return capsys.readouterr().out


@pytest.mark.parametrize("command", [[], *([c] for c in aeframe.cli.COMMANDS)])
def test_help_has_no_rest_markup_and_shows_every_default(command, capsys):
    text = _help(command, capsys)
    assert "``" not in text and not re.search(r":(func|class|mod|meth):`", text), text
    parser = aeframe.cli.build_parser()
    sub = parser
    if command:
        sub = next(a for a in parser._subparsers._actions
                   if hasattr(a, "choices") and isinstance(a.choices, dict)).choices[command[0]]
    flat = " ".join(text.split())
    for action in sub._actions:
        if not action.option_strings or action.dest in ("help", "version"):
            continue
        assert action.help, f"{command} {action.option_strings} has no help"
        if action.default is not None and action.default is not False and action.default != []:
            # the default is on the page, in the option's own words or argparse's
            assert "default" in " ".join(action.help.split()).lower() or \
                f"(default: {action.default})" in flat, (command, action.option_strings)


def test_version_comes_from_the_package_metadata(capsys):
    from importlib.metadata import version
    with pytest.raises(SystemExit):
        aeframe.cli.main(["--version"])
    assert capsys.readouterr().out.strip() == f"aeframe {version('aeframe')}"


def test_progress_logs_lines_when_not_a_terminal():
    buf = io.StringIO()                       # not a TTY
    with Progress(4, "study demo", "job", stream=buf, interval=0.0) as bar:
        assert bar.mode == "log"
        for _ in range(4):
            bar.update(1)
        bar.set_postfix(failed=1)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("study demo: 1/4 jobs (25 %)") and "left" in lines[0]
    assert lines[-1].startswith("study demo: 4/4 jobs (100 %)") and lines[-1].endswith("failed=1")
    quiet = io.StringIO()
    with Progress(3, "x", stream=quiet, enabled=False) as bar:
        bar.update(3)
    assert quiet.getvalue() == "" and bar.mode == "off"


def test_progress_interval_limits_the_lines():
    buf = io.StringIO()
    with Progress(1000, "mcmc", "step", stream=buf, interval=3600.0) as bar:
        for _ in range(1000):
            bar.update(1)
    assert buf.getvalue().splitlines() == [buf.getvalue().splitlines()[-1]]   # only the last one
    assert "1000/1000 steps" in buf.getvalue()


def test_replicates_and_set_shrink_a_study():
    path = EXAMPLES / "studies" / "flexibility_sweep.toml"
    full = load_spec(path)
    assert full.study.replicates == 20
    small = load_spec(path, replicates=3)
    assert small.study.replicates == 3
    assert "overridden on the command line" in small.text and "study.replicates=3" in small.text
    other = load_spec(path, ["study.replicates=2", "data[0].noise=[0.01]", "models[1].options.keep=[1]"])
    assert other.study.replicates == 2 and other.data[0].noise == [0.01]
    assert other.models[1].options == {"keep": [1]}


def test_bad_overrides_are_named_errors():
    doc = {"study": {"replicates": 2}, "models": [{"name": "full"}]}
    with pytest.raises(InputError, match="not key=value"):
        apply_overrides(doc, ["study.replicates"])
    with pytest.raises(InputError, match=r"models\[3\] does not exist"):
        apply_overrides(doc, ["models[3].name=rigid"])
    assert apply_overrides(doc, ["study.name=quick run"])["study"]["name"] == "quick run"
    assert doc["study"] == {"replicates": 2}                   # the input is not modified
    path = EXAMPLES / "studies" / "flexibility_sweep.toml"
    with pytest.raises(InputError, match="replicatez"):         # a typo is an unknown key
        load_spec(path, ["study.replicatez=3"])


def test_study_check_with_replicates(capsys):
    path = EXAMPLES / "studies" / "flexibility_sweep.toml"
    assert aeframe.cli.main(["study", str(path), "--check", "--replicates", "2"]) == 0
    out = capsys.readouterr().out
    assert "108" in out, out          # 9 scales x 2 noise levels x 2 replicates x 3 models
