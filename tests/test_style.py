"""Our own rules, checked in the test command: ruff's agreed rule set, the import-linter layer
contracts, no private-module (or private-name) imports across packages, and numpydoc checks of
the public API."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import subprocess
import sys
from pathlib import Path


import leafprobe

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

#: numpydoc checks every public name passes (``numpydoc.validate`` codes): a docstring exists (GL08),
#: every parameter is documented (PR01), every documented parameter exists (PR02), in the order of
#: the signature (PR03), closing quotes on their own line (GL02), a generator documents what it
#: yields (YD01).
NUMPYDOC_CHECKS = {"GL08", "PR01", "PR02", "PR03", "GL02", "YD01"}
#: Checks of the parameters, which a class that inherits its ``__init__`` (a pydantic model, an
#: enum, a protocol, an exception or backend subclass) documents where that ``__init__`` is.
SIGNATURE_CHECKS = {"PR01", "PR02", "PR03"}

def test_ruff_finds_nothing():
    r = subprocess.run([str(BIN / "ruff"), "check", "leafprobe", "tests", "benchmarks", "scripts"],
                       cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_import_contracts_hold():
    r = subprocess.run([str(BIN / "lint-imports")], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_import_contracts_catch_a_wrong_import(tmp_path):
    """The contracts are not vacuous: a core module importing the command line is refused."""
    import shutil

    copy = tmp_path / "repo"
    shutil.copytree(REPO / "leafprobe", copy / "leafprobe", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copyfile(REPO / "pyproject.toml", copy / "pyproject.toml")
    geometry = copy / "leafprobe" / "geometry.py"
    geometry.write_text(geometry.read_text() + "\nfrom leafprobe.cli import app  # noqa: E402,F401\n")
    r = subprocess.run([str(BIN / "lint-imports")], cwd=copy, capture_output=True, text=True,
                       env={"PYTHONPATH": str(copy), "PATH": str(BIN)})
    assert r.returncode != 0 and "leafprobe.geometry is not allowed to import leafprobe.cli" in r.stdout, r.stdout


def _modules():
    for path in sorted((REPO / "leafprobe").rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), path


def _package_of(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else parts[0]


def _private_imports(module: str, path: Path) -> list[str]:
    """Imports by ``module`` of another package's private module or private name."""
    bad = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("leafprobe."):
            targets = [(node.module, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [(a.name, "") for a in node.names if a.name.startswith("leafprobe.")]
        else:
            continue
        for target, name in targets:
            parts = target.split(".")
            private = [p for p in parts[1:] + [name] if p.startswith("_") and not p.startswith("__")]
            if private and _package_of(target) != _package_of(module) and parts[1] != "_json":
                bad.append(f"{module} imports {target}" + (f".{name}" if name.startswith("_") else ""))
    return bad


def test_no_private_module_is_imported_from_another_package():
    """A package uses another only through its public names (its ``__init__`` or public modules)."""
    bad = [b for module, path in _modules() for b in _private_imports(module, path)]
    assert not bad, "import these through the package's public names (its __init__):\n" + "\n".join(bad)


def test_the_private_import_rule_catches_one(tmp_path):
    """The rule is not vacuous: a private module, or a private name, of another package is refused."""
    path = tmp_path / "m.py"
    path.write_text("from leafprobe.planning._plan import plan\nfrom leafprobe.rcom import _loop\n"
                    "from leafprobe.perception import plant_mask\nfrom leafprobe.acquisition._scan import x\n")
    assert _private_imports("leafprobe.acquisition._probe", path) == [
        "leafprobe.acquisition._probe imports leafprobe.planning._plan",
        "leafprobe.acquisition._probe imports leafprobe.rcom._loop"]


def _leafprobe_imports(tree: ast.AST, known: set[str]):
    """(target module, in a function) for every leafprobe import outside ``if TYPE_CHECKING``."""
    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.ImportFrom) and (child.module or "").startswith("leafprobe"):
                for a in child.names:  # `from pkg import module` imports the module
                    sub = f"{child.module}.{a.name}"
                    yield (sub if sub in known else child.module), inner
            elif isinstance(child, ast.Import):
                yield from ((a.name, inner) for a in child.names if a.name.startswith("leafprobe"))
            yield from visit(child, inner)
    yield from visit(tree, False)


def test_no_import_inside_a_function_hides_a_cycle():
    """An import inside a function is there for load time only: with every import at the top of
    its module there would be no import cycle (loading the target never loads the importing module)."""
    paths = dict(_modules())
    top: dict[str, set[str]] = {m: set() for m in paths}
    local: list[tuple[str, str]] = []
    for module, path in paths.items():
        for target, in_function in _leafprobe_imports(ast.parse(path.read_text()), set(paths)):
            top[module].add(target)
            if in_function:
                local.append((module, target))

    def loads(start: str, loading: set[str]) -> set[str]:
        seen, todo = set(loading), [start]
        while todo:
            m = todo.pop()
            parts = m.split(".")
            for x in [".".join(parts[:i]) for i in range(1, len(parts) + 1)] + sorted(top.get(m, ())):
                if x in paths and x not in seen:
                    seen.add(x)
                    todo.append(x)
        return seen

    hidden = []
    for module, target in local:
        parts = module.split(".")
        packages = {".".join(parts[:i]) for i in range(1, len(parts))}  # already loading
        if module in loads(target, packages) - packages:
            hidden.append(f"{module} imports {target} inside a function: {target} imports {module} back")
    assert not hidden, "fix the layering (one of the two belongs below the other):\n" + "\n".join(hidden)


def _public_api():
    for info in pkgutil.walk_packages(leafprobe.__path__, "leafprobe."):
        if any(p.startswith("_") for p in info.name.split(".")[1:]):
            continue
        mod = importlib.import_module(info.name)
        for name in getattr(mod, "__all__", []):
            obj = getattr(mod, name, None)
            if inspect.isfunction(obj) or inspect.isclass(obj):
                yield f"{obj.__module__}.{obj.__qualname__}", obj


def test_every_package_declares_its_public_api():
    missing = [m for m, path in _modules() if path.name == "__init__.py" and "__all__" not in path.read_text()]
    assert not missing, missing


def test_public_api_docstrings():
    from numpydoc.validate import validate

    problems = []
    for name, obj in sorted(set(_public_api())):
        own_signature = not inspect.isclass(obj) or ("__init__" in vars(obj) and not getattr(obj, "_is_protocol", False))
        for code, msg in validate(name)["errors"]:
            if code in NUMPYDOC_CHECKS and (own_signature or code not in SIGNATURE_CHECKS):
                problems.append(f"{name}: {code} {msg}")
    assert not problems, "\n".join(problems)
