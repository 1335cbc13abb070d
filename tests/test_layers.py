"""The package's folders are its layers, and imports only flow downwards: model -> slam -> experiment ->
analysis -> study -> cli (``files`` and ``errors`` below them all), checked on every import statement,
those inside functions included."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fastslam_lite"
#: Rank of each top-level part of the package: a module may import its own rank or lower ones.
LAYERS = {"files": 0, "errors": 0, "model": 1, "slam": 2, "experiment": 3, "analysis": 4, "study": 5, "cli": 6}


def _part(module: str) -> str:
    """``fastslam_lite.slam.kernel`` -> ``slam``."""
    return module.split(".")[1]


def _imports(path: Path):
    """Every ``fastslam_lite`` module that ``path`` imports, with the line."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{path}: line {node.lineno}: relative import; use fastslam_lite.<layer>.<module>")
        names = ([node.module] if isinstance(node, ast.ImportFrom) and node.module else
                 [a.name for a in node.names] if isinstance(node, ast.Import) else [])
        for name in names:
            if name == "fastslam_lite":
                # ``from fastslam_lite import x``: x is the part imported.
                for alias in node.names:
                    if alias.name != "__version__":
                        yield f"fastslam_lite.{alias.name}", node.lineno
            elif name.startswith("fastslam_lite."):
                yield name, node.lineno


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def test_every_module_sits_in_a_known_layer():
    for path in MODULES:
        part = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        assert part in LAYERS, f"{path.relative_to(PACKAGE)}: not in a layer; the layers are {', '.join(LAYERS)}"


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(PACKAGE)) for p in MODULES])
def test_imports_flow_downwards(path):
    mine = LAYERS[path.relative_to(PACKAGE).parts[0].removesuffix(".py")]
    for module, line in _imports(path):
        theirs = LAYERS[_part(module)]
        assert theirs <= mine, (f"{path.relative_to(PACKAGE)}:{line} imports {module}, a higher layer "
                                f"({_part(module)} above {path.relative_to(PACKAGE).parts[0]})")


def test_the_check_sees_an_upward_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from fastslam_lite.study import sweep\n")
    assert [m for m, _ in _imports(bad)] == ["fastslam_lite.study"]
