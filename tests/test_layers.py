"""The package's layers point one way: no module imports one of a higher layer, or a private name of another package.

Layers, low to high: the core (``core/`` and the base modules below every physical package), cloth, collision,
coupling, fluid, the top modules that compose them (model, builder, scene, simulator, run, ...), then the front ends
(render and export, then sweeps and the viewer, then cli). Every import of ``src/sphcloth``, at module level or inside
a function, is read from the source with ``ast`` (nothing is imported), so the test holds for lazy imports too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "sphcloth"
BASE_MODULES = {"grid", "parallel", "sph_kernels", "wall_tables", "registry", "contracts", "context"}
PACKAGE_LAYERS = {"core": 0, "cloth": 1, "collision": 2, "coupling": 3, "fluid": 4}
FRONT_ENDS = {"render": 6, "export": 6, "sweeps": 7, "viewer": 7, "cli": 8, "__init__": 9}
TOP = 5


def unit_of(module: str) -> str:
    """The package (``fluid``), or for a root module its name (``simulator``), of a dotted name below sphcloth."""
    return module.split(".")[1] if module.count(".") >= 1 else "__init__"


def layer_of(unit: str) -> int:
    if unit in BASE_MODULES:
        return 0
    if unit in PACKAGE_LAYERS:
        return PACKAGE_LAYERS[unit]
    return FRONT_ENDS.get(unit, TOP)


def module_name(path: Path, src: Path = SRC) -> str:
    rel = path.relative_to(src.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1] if len(parts) > 1 else [*parts[:-1], "__init__"]
    return ".".join(parts) if parts != ["sphcloth", "__init__"] else "sphcloth"


def imports(path: Path, src: Path = SRC):
    """(line, imported module, names) of every sphcloth import in ``path``, relative ones resolved."""
    name = module_name(path, src)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "sphcloth":
                    yield node.lineno, a.name, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "sphcloth":
                continue
            names = [a.name for a in node.names]
            if target.count(".") == 0:  # from . import registry: each name may be a module
                for n in names:
                    yield node.lineno, f"sphcloth.{n}", []
            else:
                yield node.lineno, target, names


def violations(src: Path = SRC) -> list[str]:
    found = []
    for path in sorted(src.rglob("*.py")):
        name = module_name(path, src)
        unit = unit_of(name) if name != "sphcloth" else "__init__"
        for line, target, names in imports(path, src):
            other = unit_of(target)
            where = f"{path.relative_to(src.parent)}:{line}"
            if other == unit:
                continue
            if layer_of(other) > layer_of(unit):
                found.append(f"{where}: {unit} (layer {layer_of(unit)}) imports {target} (layer {layer_of(other)})")
            elif layer_of(other) == layer_of(unit) and other in PACKAGE_LAYERS | FRONT_ENDS:
                found.append(f"{where}: {unit} imports {target} beside it (same layer)")
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private:
                found.append(f"{where}: imports private {', '.join(private)} of {target}")
    return found


def test_no_import_points_up_or_at_a_private_name():
    found = violations()
    assert not found, "imports against the layers:\n" + "\n".join(found)


def test_the_check_sees_an_upward_and_a_private_import(tmp_path):
    """The check itself: a copy of the tree with one upward and one private import added fails with both named."""
    import shutil

    copy = tmp_path / "sphcloth"
    shutil.copytree(SRC, copy, ignore=shutil.ignore_patterns("__pycache__"))
    target = copy / "cloth" / "sheet.py"
    target.write_text(target.read_text() + "\n\ndef _late():\n    from ..fluid.dfsph import DFSPHSolver  # noqa\n")
    other = copy / "collision" / "config.py"
    other.write_text(other.read_text() + "\nfrom ..cloth.sheet import _late  # noqa\n")
    found = violations(copy)
    assert any("cloth/sheet.py" in f and "imports sphcloth.fluid.dfsph" in f for f in found), found
    assert any("collision/config.py" in f and "private _late" in f for f in found), found


@pytest.mark.parametrize("unit", sorted(PACKAGE_LAYERS))
def test_every_package_exists(unit):
    """The layer table names real packages (a renamed one would make the check vacuous)."""
    assert (SRC / unit / "__init__.py").is_file()
