"""Check the package's import layering.

1. Static: every ``import`` of an acvstereo module, at module level or inside a function, is an edge;
   print each cycle (strongly connected component) of that graph. Implicit parent-package imports are
   not edges (importing ``acvstereo.models.acvnet`` always runs ``acvstereo/__init__`` first).
2. Dynamic: import every module alone in a fresh interpreter, so that no import works only because
   another module happened to be imported first.

Usage: ``python scripts/check_imports.py [--static-only] [--jobs N] [MODULE ...]`` (modules: the
dynamic check's subset, default all); exit status 1 on any cycle or failed import.
"""
from __future__ import annotations

import argparse
import ast
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "src" / "acvstereo"
# Not imported in the dynamic check: ``__main__`` runs the command line.
SKIPPED = {"acvstereo.__main__"}


def module_files() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the package."""
    modules = {}
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        parts = path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        modules[name] = path
    return modules


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    base = module.split(".") if is_package else module.split(".")[:-1]
    if node.level > 1:
        base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else [])) if node.level else node.module or ""


def imports_of(module: str, path: Path, known: set[str]) -> set[str]:
    """The acvstereo modules ``module`` imports anywhere in its source."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, path.name == "__init__.py", node)
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)
    return {name for name in found if name in known and name != module}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, result = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in graph[node]:
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while not component or component[-1] != node:
                component.append(stack.pop())
                on_stack.discard(component[-1])
            if len(component) > 1:
                result.append(sorted(component))

    sys.setrecursionlimit(10_000)
    for node in sorted(graph):
        if node not in index:
            visit(node)
    return result


def _is_parent(package: str, module: str) -> bool:
    return module.startswith(package + ".")


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules it imports, without edges from a module to its own parent packages."""
    files = module_files()
    known = set(files)
    return {name: {t for t in imports_of(name, path, known) if not _is_parent(t, name)}
            for name, path in files.items()}


def import_alone(module: str) -> tuple[str, str]:
    """``(module, error)``; error is empty when a fresh interpreter imports it."""
    run = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True, text=True)
    return module, "" if run.returncode == 0 else (run.stderr.strip().splitlines() or ["?"])[-1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--static-only", action="store_true", help="skip the fresh-interpreter imports")
    parser.add_argument("--jobs", type=int, default=2, help="concurrent interpreters (default 2)")
    parser.add_argument("modules", nargs="*", help="import only these alone (default: every module)")
    args = parser.parse_args()
    found = cycles(import_graph())
    for component in found:
        print("import cycle:", " <-> ".join(component))
    failures = []
    if not args.static_only:
        names = args.modules or [name for name in module_files() if name not in SKIPPED]
        with ThreadPoolExecutor(args.jobs) as pool:
            failures = [(m, e) for m, e in pool.map(import_alone, names) if e]
        for module, error in failures:
            print(f"import {module} failed: {error}")
        print(f"{len(names) - len(failures)}/{len(names)} modules import alone in a fresh interpreter")
    print(f"{len(found)} import cycle(s)")
    return 1 if found or failures else 0


if __name__ == "__main__":
    sys.exit(main())
