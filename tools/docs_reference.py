"""The documentation's generated pages: the scene file reference from the pydantic schema and the command line
reference from the argparse parsers.

``docs/hooks.py`` adds both pages to the MkDocs build, so they always describe the code they are built from;
``tests/test_docs.py`` checks them against the schema and the parsers. ``python tools/docs_reference.py DIR`` writes
them to DIR for a look without MkDocs.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import types
import typing
from pathlib import Path

import annotated_types
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_SCENE = "sphere-drape"
"""The shipped scene the reference shows whole, annotated from the schema: a sheet, an emitter and a collider."""
UNIT = re.compile(r"\[([^\],]+)\]")
"""A unit in a description: the first bracketed text without a comma ([m], [kg/m^3], not [0, 0, 1])."""
BOUNDS = (
    (annotated_types.Gt, "gt", ">"),
    (annotated_types.Ge, "ge", ">="),
    (annotated_types.Lt, "lt", "<"),
    (annotated_types.Le, "le", "<="),
)

EXIT_CODES = {
    0: "done",
    2: "bad input: a scene, flag, file or checkpoint refused, in one line naming the field and the value",
    3: "the simulation went unstable (non-finite values, or fluid faster than its speed of sound); frames so far kept",
    4: "stalled: no step or frame completed within --stall-timeout; every thread's stack printed",
    5: "a file error during the run (output folder removed, disk full); files so far kept",
    130: "interrupted (Ctrl-C); files so far kept",
}


def _escape(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


# -- scene file reference --


def sections() -> list[tuple[str, type[BaseModel]]]:
    """(TOML header, model) for the scene file's top level and every table in it, depth first, in schema order."""
    from sphcloth.scene_schema import Scene

    found = [("top level", Scene)]

    def walk(model: type[BaseModel], prefix: str):
        for name, info in model.model_fields.items():
            sub, many = _nested(info.annotation)
            if sub is None:
                continue
            path = f"{prefix}{name}"
            found.append((f"[[{path}]]" if many else f"[{path}]", sub))
            walk(sub, f"{path}.")

    walk(Scene, "")
    return found


def anchor(path: str) -> str:
    """The id of a table's heading on the page: ``fluid.blocks`` -> ``fluid-blocks``."""
    return path.replace(".", "-").replace("_", "-") if path else "top-level"


def _nested(annotation) -> tuple[type[BaseModel] | None, bool]:
    """The table model an annotation holds (a model, a list of models or an optional model) and whether a list."""
    origin = typing.get_origin(annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation, False
    if origin is list:
        sub, _ = _nested(typing.get_args(annotation)[0])
        return sub, True
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            sub, many = _nested(arg)
            if sub is not None:
                return sub, many
    return None, False


def _constraints(metadata) -> list[str]:
    out = []
    for m in metadata:
        if isinstance(m, FieldInfo):  # Field(...) inside Annotated[...]: its constraints are its metadata
            out += _constraints(m.metadata)
            continue
        for cls, attr, sign in BOUNDS:
            if isinstance(m, cls):
                out.append(f"{sign} {_number(getattr(m, attr))}")
        if isinstance(m, annotated_types.MinLen) and m.min_length:
            out.append(f"min {m.min_length} items")
        if isinstance(m, annotated_types.MaxLen):
            out.append(f"max {m.max_length} items")
    lengths = [c for c in out if c.endswith(" items")]
    if len(lengths) == 2 and lengths[0].split()[1] == lengths[1].split()[1]:
        out = [c for c in out if not c.endswith(" items")] + [f"{lengths[0].split()[1]} items"]
    return out


def _number(value) -> str:
    if isinstance(value, int) and value >= 2**20 and (value & (value - 1)) == 0:
        return f"2^{value.bit_length() - 1}"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _describe_type(annotation) -> tuple[str, list[str]]:
    """(type as a reader writes it in TOML, the constraints on it and on its items)."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        base, *metadata = typing.get_args(annotation)
        text, inner = _describe_type(base)
        return text, _constraints(metadata) + inner
    if annotation is type(None):
        return "", []
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "table", []
    if origin is list:
        text, inner = _describe_type(typing.get_args(annotation)[0])
        return f"list of {text}s" if text == "table" else f"list of {text}", [f"each {c}" for c in inner]
    if origin in (typing.Union, types.UnionType):
        parts = [_describe_type(a) for a in typing.get_args(annotation)]
        texts = [t for t, _ in parts if t]
        constraints = []
        for t, c in parts:
            constraints += [f"{t}: {x}" for x in c] if len(texts) > 1 else c
        return " or ".join(texts), constraints
    if origin is typing.Literal:
        return "string", ["one of " + ", ".join(f'"{v}"' for v in typing.get_args(annotation))]
    return {float: "float", int: "integer", str: "string", bool: "boolean"}.get(annotation, str(annotation)), []


def _toml(value) -> str:
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "inf (no limit)" if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return str(value)


def field_row(model: type[BaseModel], name: str) -> dict:
    """One key of a table: its type, default, unit, allowed values and description."""
    info = model.model_fields[name]
    text, constraints = _describe_type(info.annotation)
    constraints = _constraints(info.metadata) + constraints
    if info.default is not PydanticUndefined:
        default = _toml(info.default)
    elif info.default_factory is not None:
        default = _toml(info.default_factory())
    else:
        default = "required"
    description = info.description or ""
    unit = UNIT.search(description)
    return {
        "key": name,
        "type": text,
        "default": default,
        "unit": unit.group(1) if unit else "",
        "range": ", ".join(dict.fromkeys(c for c in constraints if "allow_inf_nan" not in c)),
        "description": description,
    }


def _methods_table(kind: str) -> list[str]:
    from sphcloth import registry

    lines = ["", "| name | method |", "| --- | --- |"]
    default = registry.DEFAULTS[kind]
    for name, text in registry.describe(kind).items():
        mark = " (default)" if name == default else ""
        lines.append(f"| `{name}`{mark} | {_escape(text)} |")
    return lines


def _materials_table() -> list[str]:
    from sphcloth.cloth.materials import MATERIALS

    keys = sorted({k for preset in MATERIALS.values() for k in preset})
    lines = ["", "`material` presets fill the keys a `[[cloth]]` table leaves out:", ""]
    lines.append("| preset | " + " | ".join(f"`{k}`" for k in keys) + " |")
    lines.append("| --- |" + " --- |" * len(keys))
    for name, preset in MATERIALS.items():
        lines.append(f"| `{name}` | " + " | ".join(_toml(preset.get(k, "")) for k in keys) + " |")
    return lines


def scene_reference() -> str:
    """The scene file reference page (Markdown)."""
    from sphcloth import registry
    from sphcloth.scene import shipped_scenes

    methods = {field: kind for kind, field in registry.FIELDS.items()}
    lines = [
        "# Scene file reference",
        "",
        "A scene is a TOML file, read strictly: an unknown key, a wrong type or a value out of range is refused in one",
        "line naming the key and the value (`sphcloth validate FILE` checks a file without running it). Units are SI.",
        "This page is generated from the schema (`sphcloth.scene_schema`, `sphcloth.collision.config`) when the site",
        "is built. A table's default *required* means the key must be given; *unset* means it may be left out.",
        "",
    ]
    for header, model in sections():
        path = "" if header == "top level" else header.strip("[]")
        lines += [f"## {header if path else 'Top level'} {{ #{anchor(path)} }}", ""]
        doc = (model.__doc__ or "").strip()
        if doc and model.__module__.startswith("sphcloth") and "pydantic" not in doc.lower():
            lines += [" ".join(doc.split()), ""]
        lines += ["| key | type | default | unit | allowed | description |", "| --- | --- | --- | --- | --- | --- |"]
        extra = []
        for name in model.model_fields:
            row = field_row(model, name)
            dotted = f"{path}.{name}" if path else name
            kind = methods.get(dotted)
            if kind is not None:
                row["range"] = "a registered name: " + ", ".join(f'"{n}"' for n in registry.names(kind))
                extra += ["", f"Registered methods for `{dotted}`:", *_methods_table(kind)]
            sub, _ = _nested(model.model_fields[name].annotation)
            if sub is not None:
                row["type"] += f" ([{dotted}](#{anchor(dotted)}))"
            cells = [f"`{row['key']}`", row["type"], f"`{row['default']}`", row["unit"], row["range"]]
            lines.append("| " + " | ".join(_escape(c) for c in [*cells, row["description"]]) + " |")
        if path == "cloth":
            extra += _materials_table()
        lines += [*extra, ""]
    lines += _example(shipped_scenes()[EXAMPLE_SCENE])
    return "\n".join(lines) + "\n"


def _example(path: Path) -> list[str]:
    """The shipped scene at ``path``, each key without a comment of its own annotated with its description."""
    rows = {}
    for header, model in sections():
        for name in model.model_fields:
            rows[(header.strip("[]") if header != "top level" else "", name)] = field_row(model, name)
    out, table = [], ""
    for line in path.read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            table = stripped.strip("[]")
        key = stripped.split("=", 1)[0].strip() if "=" in stripped and not stripped.startswith("#") else None
        row = rows.get((table, key)) if key else None
        if row and "#" not in line:
            unit = f" [{row['unit']}]" if row["unit"] and f"[{row['unit']}]" not in row["description"] else ""
            note = f"# {row['description']}{unit}"
            line = f"{line:<32} {note}" if len(line) < 32 else f"{line}  {note}"
        out.append(line)
    return [
        f"## A complete scene: `{path.stem}`",
        "",
        f"The shipped scene `{path.stem}` (`src/sphcloth/scenes/{path.name}`, run it with `sphcloth run {path.stem}`),",
        "each key annotated with its description from the schema:",
        "",
        "```toml",
        *out,
        "```",
    ]


# -- command line reference --


def subcommands(parser: argparse.ArgumentParser | None = None) -> dict[str, argparse.ArgumentParser]:
    """name -> parser of every ``sphcloth`` subcommand, in the order ``build_parser`` adds them."""
    if parser is None:
        from sphcloth.cli import build_parser

        parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _help_of(parser: argparse.ArgumentParser) -> dict[str, str]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return {a.dest: a.help or "" for a in action._choices_actions}
    return {}


ARGUMENT_TYPES = {
    "positive_int": "integer > 0",
    "positive_number": "number > 0",
    "seed_value": "integer in 0..2^63-1",
    "thread_count": "integer in 1..{MAX_THREADS}",
    "port_number": "integer in 1..65535",
    "seconds": "seconds > 0",
}
"""What each of ``sphcloth.cli``'s argument types accepts."""


def _value(action: argparse.Action) -> str:
    if action.nargs == 0:
        return ""
    if action.choices is not None:
        return "`{" + ",".join(str(c) for c in action.choices) + "}`"
    from sphcloth.cli import MAX_THREADS

    accepts = ARGUMENT_TYPES.get(getattr(action.type, "__name__", ""), "").format(MAX_THREADS=MAX_THREADS)
    return f"`{action.metavar or action.dest.upper()}`" + (f" ({accepts})" if accepts else "")


def cli_reference() -> str:
    """The command line reference page (Markdown)."""
    from sphcloth.cli import build_parser

    parser = build_parser()
    helps = _help_of(parser)
    lines = [
        "# Command line reference",
        "",
        f"`{parser.prog}`: {parser.description} This page is generated from the argparse parsers",
        "(`sphcloth.cli.build_parser`) when the site is built; `sphcloth COMMAND --help` prints the same.",
        "",
        "| command | what it does |",
        "| --- | --- |",
    ]
    subs = subcommands(parser)
    lines += [f"| [`{name}`](#sphcloth-{name}) | {_escape(helps.get(name, ''))} |" for name in subs]
    for name, sub in subs.items():
        sub.formatter_class = lambda prog: argparse.HelpFormatter(prog, width=100)
        usage = sub.format_usage().removeprefix("usage: ").replace("\n" + " " * len("usage: "), "\n").strip()
        lines += ["", f"## sphcloth {name}", "", _escape(helps.get(name, "")).capitalize() + ".", ""]
        lines += ["```text", usage, "```", ""]
        lines += ["| argument | value | default | description |", "| --- | --- | --- | --- |"]
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            flag = ", ".join(action.option_strings) or action.dest
            default = action.default
            shown = "" if default in (None, False, argparse.SUPPRESS) else f"`{default}`"
            cells = [f"`{flag}`", _value(action), shown, action.help or ""]
            lines.append("| " + " | ".join(_escape(c) for c in cells) + " |")
    lines += ["", "## Exit codes", "", "| code | meaning |", "| --- | --- |"]
    lines += [f"| {code} | {_escape(text)} |" for code, text in EXIT_CODES.items()]
    return "\n".join(lines) + "\n"


PAGES = {"reference/scene.md": scene_reference, "reference/cli.md": cli_reference}
"""The generated pages, by their path under docs/."""


def main(argv: list[str] | None = None) -> int:
    out = Path((argv or sys.argv[1:] or ["site-reference"])[0])
    for uri, make in PAGES.items():
        path = out / uri
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(make())
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
