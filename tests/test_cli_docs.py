"""docs/cli.md is kept in step with the Typer app: every command, option and default of the app appears in its
section of the page, and every command the page documents exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import typer.main
from typer.core import TyperGroup, TyperOption

from ust_bench.cli import app

DOC = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def _commands() -> dict[str, typer.core.TyperCommand]:
    """Command path ("train", "plot scene") -> its command, every leaf of the app."""
    root = typer.main.get_command(app)
    out: dict[str, typer.core.TyperCommand] = {}

    def walk(group: TyperGroup, prefix: str) -> None:
        for name, cmd in group.commands.items():
            if isinstance(cmd, TyperGroup):
                walk(cmd, f"{prefix}{name} ")
            else:
                out[f"{prefix}{name}"] = cmd

    assert isinstance(root, TyperGroup)
    walk(root, "")
    return out


def _sections() -> dict[str, str]:
    """``## heading`` -> its text (up to the next heading of the same level)."""
    text = DOC.read_text()
    parts = re.split(r"^## (.+)$", text, flags=re.M)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts), 2)}


def _section_of(command: str, sections: dict[str, str]) -> str:
    top = command.split()[0]
    if top not in sections:
        pytest.fail(f"docs/cli.md has no '## {top}' section for `ust-bench {command}`")
    return sections[top]


COMMANDS = _commands()


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_option_and_default_is_documented(command: str) -> None:
    section = _section_of(command, _sections())
    if " " in command:
        assert f"ust-bench {command}" in section, f"`ust-bench {command}` is not in its section"
    missing, no_default = [], []
    for param in COMMANDS[command].params:
        if not isinstance(param, TyperOption) or param.hidden or param.name == "help":
            continue
        names = [o for o in param.opts + param.secondary_opts if o.startswith("--")]
        if not any(re.search(re.escape(n) + r"(?![\w-])", section) for n in names):
            missing.append(names[0])
            continue
        default = param.default
        if isinstance(default, bool) or default is None or callable(default) or default == ():
            # a flag documents itself by the form that changes it (e.g. --no-progress), checked above
            continue
        shown = getattr(default, "value", default)
        if str(shown) not in section:
            no_default.append(f"{names[0]} (default {shown})")
    assert not missing, f"`ust-bench {command}` options missing from docs/cli.md: {missing}"
    assert not no_default, f"`ust-bench {command}` defaults missing from docs/cli.md: {no_default}"


def test_the_root_options_are_documented() -> None:
    root = typer.main.get_command(app)
    text = DOC.read_text()
    for param in root.params:
        if isinstance(param, TyperOption) and param.name != "help":
            assert any(o in text for o in param.opts), f"docs/cli.md does not mention `ust-bench {param.opts[0]}`"


def test_every_documented_command_exists() -> None:
    tops = {c.split()[0] for c in COMMANDS}
    documented = set(_sections())
    assert documented - tops <= {"Exit codes and streams", "Environment"}, (
        f"docs/cli.md documents commands the app does not have: {sorted(documented - tops)}"
    )
    for synopsis in re.findall(r"^\s+ust-bench ([a-z]+(?: [a-z]+)?)", DOC.read_text(), flags=re.M):
        words = synopsis.split()
        assert words[0] in tops or words[0].startswith("-"), (
            f"docs/cli.md shows `ust-bench {synopsis}`: no such command"
        )
        if words[0] == "plot" and len(words) > 1:
            assert synopsis in COMMANDS, f"docs/cli.md shows `ust-bench {synopsis}`: no such command"
