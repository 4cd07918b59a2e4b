"""ARCHITECTURE.md's module table is the import graph: every module of jaxdyn is listed, and
each imports (at module level or inside functions) only modules on its own layer or below."""

import ast
import os
import re

ROOT = os.path.join(os.path.dirname(__file__), os.pardir)
PACKAGE = os.path.join(ROOT, "jaxdyn")


def _layers() -> dict[str, int]:
    """Module name (``io.urdf``; a folder ``robots/`` as ``robots``) -> layer number."""
    text = open(os.path.join(ROOT, "ARCHITECTURE.md")).read()
    table = text.split("## Modules, bottom to top", 1)[1].split("\n## ", 1)[0]
    layer, out = -1, {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.split("|")[1:-1]]
        if len(cells) != 3 or cells[0] == "layer" or set(cells[0]) <= {"-"} and cells[0]:
            continue
        if cells[0]:
            layer += 1
        for name in re.findall(r"`([\w/]+)(?:\.py|/)`", cells[1]):
            out[name.replace("/", ".")] = layer
    return out


def _modules() -> dict[str, str]:
    """Module name -> file path, for every module of the package (``__init__``/``__main__``
    and the package's own ``__init__`` excluded)."""
    out = {}
    for folder, _, files in os.walk(PACKAGE):
        for f in files:
            if f.endswith(".py") and f not in ("__init__.py", "__main__.py"):
                rel = os.path.relpath(os.path.join(folder, f), PACKAGE)[:-3]
                out[rel.replace(os.sep, ".")] = os.path.join(folder, f)
    return out


def _imports(name: str, path: str) -> set[str]:
    """The jaxdyn modules ``name`` imports (relative or absolute, anywhere in the file)."""
    package = name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
            elif node.module and node.module.split(".")[0] == "jaxdyn":
                base = []
            else:
                continue
            module = (node.module or "").split(".")
            if module and module[0] == "jaxdyn":
                module = module[1:]
            prefix = [p for p in base + module if p]
            for alias in node.names:  # `from . import spatial` imports a module
                found.add(".".join(prefix + [alias.name]))
            found.add(".".join(prefix))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "jaxdyn" and len(parts) > 1:
                    found.add(".".join(parts[1:]))
    return found


def _layer_of(name: str, layers: dict[str, int]):
    while name:
        if name in layers:
            return layers[name]
        name = name.rpartition(".")[0]
    return None


def test_every_module_is_in_the_table():
    layers, modules = _layers(), _modules()
    missing = sorted(m for m in modules if _layer_of(m, layers) is None)
    assert not missing, f"modules not in ARCHITECTURE.md's table: {missing}"


def test_modules_import_only_their_layer_or_below():
    layers, modules = _layers(), _modules()
    upward = []
    for name, path in modules.items():
        own = _layer_of(name, layers)
        for dep in _imports(name, path):
            layer = _layer_of(dep, layers)
            if layer is not None and own is not None and layer > own:
                upward.append(f"{name} (layer {own}) imports {dep} (layer {layer})")
    assert not upward, "\n".join(sorted(upward))


def test_the_layering_check_sees_imports():
    """The checker is not vacuous: it finds the chain kernels importing the traversal."""
    layers, modules = _layers(), _modules()
    assert "tree" in _imports("kernels.chain", modules["kernels.chain"])
    assert _layer_of("kernels.chain", layers) > _layer_of("tree", layers)
