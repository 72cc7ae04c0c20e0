"""The variants of a sweep: dotted scene keys and their value lists, the cartesian product times the seeds, each variant
validated as a whole scene before anything runs.

A key is a dotted path into the scene's TOML table: ``fluid.viscosity``, ``cloth.0.stretch_stiffness`` (an integer
indexes a list: the first ``[[cloth]]``), ``simulation.dt``, ``fluid.spheres.1.velocity``. Values on the command line
are TOML values separated by commas (``--vary fluid.spheres.0.velocity=[0,0,-1],[0,0,-2]``); a bare word is a string
(``--vary simulation.coupling=exact,harada2007``). A sweep file is a scene file plus a ``[sweep]`` table whose keys are
dotted keys (quoted or as TOML's nested tables) and whose values are lists, and optionally ``seeds = N``.

Every variant is the base scene with its values set, validated by the scene schema and its checks
(``scene.parse_scene`` and ``scene.check_scene`` at ``--particles``), so a bad key or value refuses the whole sweep
with one line naming the variant, the key and the value (``SweepError``).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

from ..scene import Scene, SceneError, check_scene, parse_scene, parse_toml, shipped_scenes

SEED_KEY = "simulation.seed"
MAX_VARIANTS = 100_000
"""The most variants one sweep may have: each is validated before anything runs (0.1-0.2 s each)."""
BARE_WORD = re.compile(r"^[A-Za-z_][A-Za-z0-9_.+-]*$")


class SweepError(ValueError):
    """A sweep that cannot run; one line naming the variant, the key and the value."""


@dataclasses.dataclass(frozen=True)
class Variant:
    """One run of a sweep: its position, its values and the validated scene they make."""

    index: int
    """Position in the product (0-based), the row of the table."""
    params: dict[str, Any]
    """Dotted key -> the value as the validated scene holds it (a float where the schema wants one)."""
    scene: Scene
    data: dict
    """The variant's scene table (what was given, mesh paths made absolute): what the worker rebuilds it from."""
    id: str
    """Names the run folder ``runs/<id>``: a digest of the scene table, the frames and the particle count, so the same
    variant keeps its folder when a sweep is rerun or grows."""

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={format_value(v)}" for k, v in self.params.items())


def format_value(value) -> str:
    """A value as one writes it on the command line: ``1.5``, ``[0,0,-1]``, ``exact``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}" if math.isfinite(value) else repr(value)
    if isinstance(value, list | tuple):
        return "[" + ",".join(format_value(v) for v in value) + "]"
    return str(value)


def split_values(text: str) -> list[str]:
    """``text`` split at the commas outside brackets, braces and quotes."""
    items, depth, quote, start = [], 0, None, 0
    for k, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:k])
            start = k + 1
    items.append(text[start:])
    return [item.strip() for item in items]


def parse_value(item: str, key: str):
    """One TOML value, or a bare word as a string."""
    try:
        return tomllib.loads(f"v = {item}")["v"]
    except tomllib.TOMLDecodeError:
        if BARE_WORD.match(item):
            return item
        raise SweepError(f"--vary {key}: '{item}' is neither a TOML value nor a bare word") from None


def parse_vary(text: str) -> tuple[str, list]:
    """``KEY=V1,V2,...`` -> (key, values); ``KEY=`` gives no values (an empty product, refused later)."""
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SweepError(f"--vary: '{text}' is not KEY=V1,V2,... (a dotted scene key such as fluid.viscosity)")
    if not values.strip():
        return key, []
    items = split_values(values)
    for item in items:
        if not item:
            raise SweepError(f"--vary {key}: an empty value in '{values}'")
    return key, [parse_value(item, key) for item in items]


def flatten_sweep_table(table: dict, source: str) -> tuple[dict[str, list], int | None]:
    """A ``[sweep]`` table -> (dotted key -> values, seeds or None)."""
    keys: dict[str, list] = {}
    seeds = None

    def walk(node: dict, prefix: str):
        nonlocal seeds
        for name, value in node.items():
            key = f"{prefix}{name}"
            if key == "seeds":
                if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                    raise SweepError(f"{source}: sweep.seeds: {value!r} is not a positive count")
                seeds = value
            elif isinstance(value, dict):
                walk(value, f"{key}.")
            elif isinstance(value, list):
                keys[key] = value
            else:
                raise SweepError(f"{source}: sweep.{key}: {value!r} is not a list of values")

    walk(table, "")
    return keys, seeds


def set_dotted(data: dict, key: str, value) -> None:
    """Set the dotted ``key`` in the scene table ``data``; a missing table is made (the schema then judges the key)."""
    parts = key.split(".")
    if any(not p for p in parts):
        raise SweepError(f"{key}: not a dotted scene key (an empty part)")
    node: Any = data
    for depth, part in enumerate(parts):
        where, last = ".".join(parts[: depth + 1]), depth == len(parts) - 1
        parent = ".".join(parts[:depth]) or "the scene"
        if isinstance(node, list):
            if not part.isdigit():
                raise SweepError(f"{where}: {parent} is a list, indexed by 0..{len(node) - 1}, not '{part}'")
            k = int(part)
            if k >= len(node):
                raise SweepError(f"{where}: {parent} has {len(node)} entries (0..{len(node) - 1}), no {k}")
        elif isinstance(node, dict):
            k = part
            if not last and k not in node:
                if parts[depth + 1].isdigit():
                    raise SweepError(f"{where}: the scene has no {where} to index")
                node[k] = {}
        else:
            raise SweepError(f"{where}: {parent} is a value ({node!r}), not a table or a list")
        if last:
            node[k] = copy.deepcopy(value)
        else:
            node = node[k]


def get_dotted(data, key: str):
    node = data
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


@dataclasses.dataclass
class SweepSpec:
    """What a sweep varies over what base scene (before validation)."""

    base: dict
    source: str
    base_dir: Path
    keys: dict[str, list]
    seeds: int | None = None


def load_sweep_spec(scene, vary: dict[str, list] | None = None, seeds: int | None = None) -> SweepSpec:
    """The base scene (a shipped name, a scene or sweep file, a Scene, or a scene table) and what varies over it.

    Keys of a sweep file's ``[sweep]`` table and of ``vary`` add up; a key in both is refused, as is ``seeds`` given
    twice or ``simulation.seed`` varied beside ``seeds``.
    """
    keys: dict[str, list] = {}
    file_seeds = None
    if isinstance(scene, Scene):
        base, source, base_dir = scene.model_dump(mode="json", exclude_unset=True), scene.name, Path.cwd()
    elif isinstance(scene, dict):
        base, source, base_dir = copy.deepcopy(scene), str(scene.get("name", "scene")), Path.cwd()
    else:
        path = Path(scene)
        shipped = shipped_scenes()
        if not path.is_file() and str(scene) in shipped:
            path = shipped[str(scene)]
        if not path.is_file():
            raise SweepError(f"scene: '{scene}' is neither a file nor a shipped scene ({', '.join(sorted(shipped))})")
        base, source, base_dir = parse_toml(path), str(path), path.resolve().parent
    if isinstance(base.get("sweep"), dict):
        keys, file_seeds = flatten_sweep_table(base.pop("sweep"), source)
    for key, values in (vary or {}).items():
        if key in keys:
            raise SweepError(f"--vary {key}: the sweep file's [sweep] table varies it already")
        if not isinstance(values, list | tuple):
            raise SweepError(f"vary: {key}: {values!r} is not a list of values")
        keys[key] = list(values)
    if seeds is not None and file_seeds is not None:
        raise SweepError(f"--seeds {seeds}: the sweep file gives seeds = {file_seeds} already")
    seeds = seeds if seeds is not None else file_seeds
    if seeds is not None and (isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1):
        raise SweepError(f"--seeds: {seeds!r} is not a positive count")
    if seeds is not None and SEED_KEY in keys:
        raise SweepError(f"--seeds {seeds}: {SEED_KEY} is varied as a key too; give one or the other")
    return SweepSpec(base=base, source=source, base_dir=base_dir, keys=keys, seeds=seeds)


def expand(spec: SweepSpec, *, frames: int, particles: int | None = None) -> list[Variant]:
    """Every variant of ``spec``, validated: the product of the keys' values in the order given (the last key
    varying fastest), each repeated for seeds 0..seeds-1 (``simulation.seed``). Raises SweepError on the first variant
    that is not a valid scene, on an empty product and on a sweep that varies nothing."""
    keys = dict(spec.keys)
    if spec.seeds is not None:
        keys[SEED_KEY] = list(range(spec.seeds))
    if not keys:
        raise SweepError("nothing to vary: give --vary KEY=V1,V2,..., --seeds N or a sweep file's [sweep] table")
    for key, values in keys.items():
        if not values:
            raise SweepError(f"{key}: no values, so the product of the variants is empty")
    count = math.prod(len(v) for v in keys.values())
    if count > MAX_VARIANTS:
        sizes = " x ".join(str(len(v)) for v in keys.values())
        raise SweepError(f"the product is {sizes} = {count:,} variants, more than a sweep's {MAX_VARIANTS:,}")
    variants = []
    for index, values in enumerate(itertools.product(*keys.values())):
        given = dict(zip(keys, values, strict=True))
        label = ", ".join(f"{k}={format_value(v)}" for k, v in given.items())
        source = f"variant {index} ({label})"
        data = copy.deepcopy(spec.base)
        try:
            for key, value in given.items():
                set_dotted(data, key, value)
        except SweepError as e:
            raise SweepError(f"{source}: {e}") from None
        variants.append(validate_variant(index, data, given, source, spec.base_dir, frames, particles))
    return variants


def validate_variant(index, data, given, source, base_dir, frames, particles) -> Variant:
    """The scene ``data`` checked as ``sphcloth run`` checks one (at ``particles``), as a Variant."""
    try:
        scene = parse_scene(data, source=source, base_dir=base_dir)
        check_scene(scene, source, particles=particles)
    except SceneError as e:
        message = str(e)
        raise SweepError(message if message.startswith(source) else f"{source}: {message}") from None
    dump = scene.model_dump(mode="json")
    params = {key: get_dotted(dump, key) for key in given}
    table = scene.model_dump(mode="json", exclude_unset=True)
    digest = hashlib.sha256(
        json.dumps({"scene": table, "frames": frames, "particles": particles}, sort_keys=True).encode()
    ).hexdigest()
    return Variant(index=index, params=params, scene=scene, data=table, id=digest[:12])
