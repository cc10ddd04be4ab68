"""The docs' generated reference blocks, made from the declarations they describe.

    .venv/bin/python scripts/dev/docs_reference.py          # rewrite the generated blocks
    .venv/bin/python scripts/dev/docs_reference.py --check  # exit 1 if a block is stale (make lint)

Each block sits between `<!-- generated:KIND -->` and `<!-- /generated:KIND -->` in a page of
docs/reference/; the prose around it is written by hand. What each kind reads, and nothing else:

    options  aobake.config.specs() ({field name: Spec}) with these Spec attributes: help, group,
             choices, short, flag, invert, metavar, commands, shown_default, in_config, key;
             aobake.config.GROUPS (the order of the groups); each field's default from
             dataclasses.fields(aobake.config.BakeSettings)
    config   the same, plus Spec.lo, Spec.hi, Spec.range, Spec.speed_only and the field's declared type
             (its annotation string); aobake.exchange.configfile.ASSET_KEYS and PATH_KEYS
    cli      click's own help text of the group aobake.cli.main and of every command under it,
             a group's subcommands included (rendered at a fixed width of 100 columns, so the terminal does not matter)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import sys
from collections.abc import Callable

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, ROOT)

from aobake.config import GROUPS, BakeSettings, specs  # noqa: E402

WIDTH = 100  # columns of the rendered --help text
BLOCK = re.compile(r"(<!-- generated:(?P<kind>[a-z]+) -->\n)(?P<body>.*?)(<!-- /generated:(?P=kind) -->)", re.S)


def cell(text: str) -> str:
    """Text made safe for a Markdown table cell (a pipe would end the cell)."""
    return text.replace("|", "\\|")


def code_list(values) -> str:
    return ", ".join(f"`{v}`" for v in values)


def fields() -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(BakeSettings)}


def shown_default(default, spec) -> str:
    """The default as people read it: 'off' for a switch, 'unlimited' for inf, 'none' for None."""
    if spec.shown_default is not None:
        return spec.shown_default
    if isinstance(default, bool):
        return "off"
    if isinstance(default, float) and math.isinf(default):
        return "unlimited"
    if default is None or default == ():
        return "none"
    return str(default)


def flag_of(name: str, spec, default) -> str:
    """`-r, --resolution`, `--from HIGH`, `--no-cache`: the option as it is typed."""
    if isinstance(default, bool) and spec.invert:
        flag = spec.invert
    else:
        flag = spec.flag or f"--{name.replace('_', '-')}"
        if spec.metavar:
            flag += f" {spec.metavar}"
    return f"`{spec.short}, {flag}`" if spec.short else f"`{flag}`"


def only(spec) -> str:
    return f" (only `{'`, `'.join(spec.commands)}`)" if spec.commands else ""


def by_group() -> list[tuple[str, list[tuple[str, object]]]]:
    """[(group, [(field name, Spec), ...]), ...] in GROUPS order, fields in declaration order."""
    items = list(specs().items())
    return [(g, [(n, s) for n, s in items if s.group == g]) for g in GROUPS if any(s.group == g for _, s in items)]


def options_block() -> str:
    """One table per group: option, values, meaning, default, TOML key."""
    defaults = {n: f.default for n, f in fields().items()}
    out = []
    for group, rows in by_group():
        out += [f"### {group}", "", "| option | values | meaning | default | TOML key |", "|---|---|---|---|---|"]
        for name, spec in rows:
            key = f"[`{spec.key or name}`](config.md#{spec.key or name})" if spec.in_config else "-"
            values = code_list(spec.choices) if spec.choices else ""
            out.append(f"| {flag_of(name, spec, defaults[name])} | {values} | {cell(spec.help)}{only(spec)} | "
                       f"{cell(shown_default(defaults[name], spec))} | {key} |")
        out.append("")
    return "\n".join(out)


def toml_value(value) -> str:
    """A default as it is written in a TOML file."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and math.isinf(value):
        return '"inf"'
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return str(value)


def allowed(name: str, spec, field) -> str:
    """What a key accepts: its choices, its integer range, or its type."""
    if spec.choices:
        text = code_list(spec.choices)
        for command, fewer in spec.choices_by_command:
            text += f" (`{command}`: {code_list(fewer)})"
        return text
    if spec.range is not None:  # a float setting: its declared range, as its check says it
        return spec.range.describe()
    if spec.lo is not None or spec.hi is not None:
        kind = "integer" if all(isinstance(v, int) for v in (spec.lo, spec.hi) if v is not None) else "number"
        lo, hi = ("" if v is None else f"{v:g}" if isinstance(v, float) else str(v) for v in (spec.lo, spec.hi))
        return f"{kind} {lo} … {hi}".replace("  ", " ")
    if spec.multiple:
        return "list of strings"
    words = {"bool": "true or false", "float": "number", "int": "integer", "str": "string"}
    kinds = [k.strip() for k in str(field.type).split("|") if k.strip() != "None"]
    return " or ".join(words.get(k, k) for k in kinds)


def config_block() -> str:
    """Every TOML key of a config, alphabetical, with its default, what it takes and its option."""
    from aobake.exchange.configfile import ASSET_KEYS, PATH_KEYS

    flds = fields()
    keyed = sorted(((spec.key or name, name, spec) for name, spec in specs().items() if spec.in_config))
    out = ["| key | default | takes | option | decides the result |", "|---|---|---|---|---|"]
    for key, name, spec in keyed:
        f = flds[name]
        default = f"`{cell(toml_value(f.default))}`" if f.default is not None else "unset"
        takes = allowed(name, spec, f) + (" (paths relative to the config)" if key in PATH_KEYS else "")
        decides = "no (speed only)" if spec.speed_only else "yes"
        anchor = f'<span id="{key}"></span>'
        out.append(f"| {anchor}`{key}` | {default} | {cell(takes)} | "
                   f"{flag_of(name, spec, f.default)} | {decides} |")
    out += ["", "Keys of an `[[asset]]` table besides the settings: " + code_list(ASSET_KEYS) + "."]
    return "\n".join(out) + "\n"


def cli_block() -> str:
    """`aobake --help` and `aobake COMMAND --help`, each under its own heading."""
    import click

    from aobake.cli import main as group

    def sections(command, ctx) -> list[str]:
        """The command's section, then those of its subcommands (`aobake cache info`)."""
        out = [f"## {ctx.command_path}", "", "```text", command.get_help(ctx).rstrip(), "```", ""]
        if isinstance(command, click.Group):
            for name in command.list_commands(ctx):
                sub = command.get_command(ctx, name)
                if sub is not None and not sub.hidden:
                    out += sections(sub, click.Context(sub, info_name=name, parent=ctx, terminal_width=WIDTH,
                                                       max_content_width=WIDTH))
        return out

    root = click.Context(group, info_name="aobake", terminal_width=WIDTH, max_content_width=WIDTH)
    return "\n".join(sections(group, root))


KINDS: dict[str, Callable[[], str]] = {"options": options_block, "config": config_block, "cli": cli_block}
PAGES = ("docs/reference/options.md", "docs/reference/config.md", "docs/reference/cli.md")


def render(text: str, page: str) -> str:
    """The page with each generated block made anew."""
    def replace(m: re.Match) -> str:
        if m["kind"] not in KINDS:
            sys.exit(f"{page}: unknown generated block {m['kind']!r} (known: {', '.join(KINDS)})")
        return f"{m.group(1)}{KINDS[m['kind']]().rstrip()}\n{m.group(4)}"

    return BLOCK.sub(replace, text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a generated block differs from its page")
    args = ap.parse_args()
    stale = []
    for page in PAGES:
        path = os.path.join(ROOT, page)
        with open(path, encoding="utf-8") as f:
            text = f.read()
        if not BLOCK.search(text):
            sys.exit(f"{page}: no <!-- generated:KIND --> block")
        new = render(text, page)
        if new == text:
            continue
        stale.append(page)
        if not args.check:
            with open(path, "w", encoding="utf-8") as f:
                f.write(new)
    if args.check and stale:
        sys.exit(f"{', '.join(stale)}: stale; run scripts/dev/docs_reference.py")


if __name__ == "__main__":
    main()
