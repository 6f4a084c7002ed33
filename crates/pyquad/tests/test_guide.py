"""docs/analysis.md runs as printed, and the type stubs describe the built native module.

The guide's ``python`` blocks run in order in one namespace (``python-sil`` blocks need a SIL
flight and are only compiled). The stub check parses ``pyquad/_pyquad/*.pyi`` and compares it
with the module: every exported name is in the stub, with the same parameters in the same order,
every class's public methods and properties too, and nothing in the stub is missing at run time.
"""

from __future__ import annotations

import ast
import inspect
import re
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

import pyquad  # noqa: E402
import pyquad._pyquad as native  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
GUIDE = REPO / "docs" / "analysis.md"
PACKAGE = Path(pyquad.__file__).parent
STUBS = PACKAGE / "_pyquad"
SUBMODULES = ("_log", "_model", "_payload", "_planner", "_sim")


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", GUIDE.read_text(), re.S)


def test_the_guides_python_examples_run_in_order(capsys: pytest.CaptureFixture[str]):
    code = blocks("python")
    assert len(code) >= 6, "the guide has fewer examples than expected"
    namespace: dict = {}
    for k, block in enumerate(code):
        exec(compile(block, f"docs/analysis.md block {k + 1}", "exec"), namespace)
    printed = capsys.readouterr().out
    # What the guide says the examples print.
    assert "complete)" in printed
    # Where the cut falls (inside a chunk, or in the records between two) decides the reason.
    assert re.search(r"False (MCAP file ended in the middle of a record|the file ends inside the record at byte \d+)", printed)
    assert "not an MCAP file" in printed and "No such file or directory" in printed
    assert "tracking_v0 - " in printed and "# Report of" in printed
    assert "10 Hz fixes: x fix σ 0.078 m, best x estimate σ 0.024 m" in printed
    for block in blocks("python-sil"):
        compile(block, "docs/analysis.md (python-sil)", "exec")


def stub_module(name: str) -> ast.Module:
    path = STUBS / ("__init__.pyi" if name == "" else f"{name}.pyi")
    assert path.is_file(), f"no stub {path}"
    return ast.parse(path.read_text())


def stub_definitions(tree: ast.Module) -> dict[str, ast.AST]:
    out: dict[str, ast.AST] = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            out[node.name] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[node.target.id] = node
        elif isinstance(node, ast.ImportFrom):
            for alias in node.names:
                out[alias.asname or alias.name] = node
    return out


def stub_parameters(node: ast.FunctionDef) -> list[str]:
    args = node.args
    names = [a.arg for a in [*args.posonlyargs, *args.args, *args.kwonlyargs]]
    if args.vararg:
        names.append("*" + args.vararg.arg)
    if args.kwarg:
        names.append("**" + args.kwarg.arg)
    return [n for n in names if n not in ("self", "cls")]


def runtime_parameters(obj: object) -> list[str]:
    signature = inspect.signature(obj)  # from pyo3's __text_signature__
    names = []
    for p in signature.parameters.values():
        prefix = "*" if p.kind is p.VAR_POSITIONAL else "**" if p.kind is p.VAR_KEYWORD else ""
        names.append(prefix + p.name)
    return [n for n in names if n not in ("self", "cls", "$self", "$type")]


def stub_members(node: ast.ClassDef) -> dict[str, ast.FunctionDef]:
    return {n.name: n for n in node.body if isinstance(n, ast.FunctionDef)}


@pytest.mark.parametrize("name", ["", *SUBMODULES])
def test_the_stubs_describe_the_native_module(name: str):
    module = getattr(native, name) if name else native
    where = f"pyquad._pyquad{'.' + name if name else ''}"
    tree = stub_module(name)
    defined = stub_definitions(tree)
    exported = [n for n in module.__all__ if n not in SUBMODULES]
    missing = [n for n in exported if n not in defined]
    assert not missing, f"{where}: not in the stub: {missing}"
    extra = [n for n, node in defined.items() if not n.startswith("_") and not isinstance(node, ast.ImportFrom) and not hasattr(module, n)]
    assert not extra, f"{where}: in the stub, not at run time: {extra}"
    for n in exported:
        obj, node = getattr(module, n), defined[n]
        if inspect.isclass(obj):
            assert isinstance(node, ast.ClassDef), f"{where}.{n}: a class, not in the stub as one"
            if issubclass(obj, BaseException):
                continue
            members = stub_members(node)
            assert runtime_parameters(obj) == stub_parameters(members["__new__"]), f"{where}.{n}()"
            for attr, value in vars(obj).items():
                if attr.startswith("_"):
                    continue
                assert attr in members, f"{where}.{n}.{attr}: not in the stub"
                if callable(value) and not isinstance(value, property) and getattr(value, "__text_signature__", None):
                    target = getattr(obj, attr)
                    assert runtime_parameters(target) == stub_parameters(members[attr]), f"{where}.{n}.{attr}()"
        elif callable(obj):
            assert isinstance(node, ast.FunctionDef), f"{where}.{n}: a function, not in the stub as one"
            assert runtime_parameters(obj) == stub_parameters(node), f"{where}.{n}()"


def test_the_package_is_marked_typed_and_its_submodules_import():
    assert (PACKAGE / "py.typed").is_file()
    for name in SUBMODULES:
        assert (STUBS / f"{name}.pyi").is_file()
        module = __import__(f"pyquad._pyquad.{name}", fromlist=["_"])
        assert module is getattr(native, name)
    # Every public Python module of the package has a docstring and its public functions too.
    for name in ("log", "plots", "report", "sim"):
        module = __import__(f"pyquad.{name}", fromlist=["_"])
        assert module.__doc__, name
        for public in module.__all__:
            obj = getattr(module, public)
            if inspect.isfunction(obj) or inspect.isclass(obj):
                assert obj.__doc__, f"pyquad.{name}.{public} has no docstring"
