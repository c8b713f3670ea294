"""lqtjax.cli.parser: the README's synopsis lists exactly the options of ``--help``."""

import re
from pathlib import Path

import pytest

from lqtjax.cli.parser import build_parser

README = Path(__file__).resolve().parents[2] / "README.md"


def _synopsis() -> dict[str, set[str]]:
    """{subcommand: options} of the README's bash block starting 'lqtjax generate ['."""
    blocks = re.findall(r"```bash\n(.*?)```", README.read_text(), re.S)
    block = next(b for b in blocks if b.startswith("lqtjax generate ["))
    out, current = {}, None
    for line in block.replace("\\\n", " ").splitlines():
        words = line.split()
        if len(words) >= 2 and words[0] == "lqtjax":
            current = words[1] if not words[1].startswith("--") else "lqtjax"
            out.setdefault(current, set())
        out[current] |= set(re.findall(r"(?<![\w-])--[a-z0-9][a-z0-9-]*", line))
    return out


def _parser_options() -> dict[str, set[str]]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    out = {"lqtjax": {o for a in parser._actions for o in a.option_strings
                      if o.startswith("--") and o != "--help"}}
    for name, p in sub.choices.items():
        out[name] = {o for a in p._actions for o in a.option_strings
                     if o.startswith("--") and o != "--help"}
    return out


def test_synopsis_is_read():
    assert {"--input", "--vmax", "--no-progress"} <= _synopsis()["generate"]


@pytest.mark.parametrize("command", ["generate", "tune", "reproduce", "lqtjax"])
def test_readme_synopsis_matches_help(command):
    assert _synopsis()[command] == _parser_options()[command]
