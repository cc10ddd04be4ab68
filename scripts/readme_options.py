"""The README's table of bake options, generated from the BakeSettings declarations.

    .venv/bin/python scripts/readme_options.py          # rewrite the table in README.md
    .venv/bin/python scripts/readme_options.py --check  # exit 1 if README.md's table is stale (make lint)

The table sits between the markers `<!-- options:begin -->` and `<!-- options:end -->`; its rows
come from `aobake.config.specs()` in the order `--help` lists them, so the README cannot drift
from the command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from aobake.config import GROUPS, BakeSettings, specs  # noqa: E402

README = os.path.join(os.path.dirname(__file__), "..", "README.md")
BEGIN, END = "<!-- options:begin -->", "<!-- options:end -->"


def shown_default(name: str, default, spec) -> str:
    if spec.shown_default is not None:
        return spec.shown_default
    if isinstance(default, bool):
        return "off"
    if isinstance(default, float) and math.isinf(default):
        return "unlimited"
    return "none" if default is None else str(default)


def flag_of(name: str, spec, default) -> str:
    if isinstance(default, bool) and spec.invert:
        flag = spec.invert
    else:
        flag = spec.flag or f"--{name.replace('_', '-')}"
        if spec.metavar:
            flag += f" {spec.metavar}"
        if spec.choices:
            flag += " " + "\\|".join(spec.choices)
    return f"`{spec.short}, {flag}`" if spec.short else f"`{flag}`"


def table() -> str:
    defaults = {f.name: f.default for f in dataclasses.fields(BakeSettings)}
    rows = sorted(specs().items(), key=lambda item: GROUPS.index(item[1].group))
    lines = ["| option | group | meaning | default | TOML key |", "|---|---|---|---|---|"]
    for name, spec in rows:
        only = f" (only `{'`, `'.join(spec.commands)}`)" if spec.commands else ""
        help_text = spec.help.replace("|", "\\|")
        key = f"`{spec.key or name}`" if spec.in_config else "-"
        lines.append(f"| {flag_of(name, spec, defaults[name])} | {spec.group} | {help_text}{only} | "
                     f"{shown_default(name, defaults[name], spec)} | {key} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if the README's table differs")
    args = ap.parse_args()
    with open(README, encoding="utf-8") as f:
        text = f.read()
    if BEGIN not in text or END not in text:
        sys.exit(f"{README}: markers {BEGIN} / {END} missing")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{BEGIN}\n{table()}\n{END}{tail}"
    if args.check:
        if new != text:
            sys.exit("README.md: the options table is stale; run scripts/readme_options.py")
        return
    with open(README, "w", encoding="utf-8") as f:
        f.write(new)


if __name__ == "__main__":
    main()
