"""The package's rooms: the numerical packages stand alone, imports run down the layers, one
name per class, short functions, and docs that say what the software does, not its history."""

import ast
import re
import subprocess
import sys
from collections import defaultdict

from conftest import ROOT

PACKAGE = ROOT / "eelrom"
NUMERICAL = ("fem", "rom", "estimation", "control")
#: bottom to top: a module may import only from rooms on a lower line
LAYERS = (
    {"errors"},
    {"fem", "rom", "store", "parallel", "recordings"},
    {"estimation", "control", "schema"},
    {"mesh"},
    {"config", "remote"},
    {"stages"},
    {"report"},
    {"cli"},
)


def room(path) -> str:
    """The top-level module or package of eelrom that the file ``path`` belongs to."""
    return path.relative_to(PACKAGE).with_suffix("").parts[0]


def imported_rooms(path) -> set[str]:
    """The other rooms of eelrom that the file ``path`` imports from (at the top or inside functions)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    package = parts if path.name == "__init__.py" else parts[:-1]
    package = package[:-1] if package[-1] == "__init__" else package
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            target = package[:len(package) - node.level + 1] + (node.module.split(".") if node.module else [])
        elif node.module and node.module.split(".")[0] == "eelrom":
            target = node.module.split(".")
        else:
            continue
        names = [target[1]] if len(target) > 1 else [a.name for a in node.names]
        out |= {n for n in names if n != room(path) and (PACKAGE / n).with_suffix(".py").exists() or (PACKAGE / n).is_dir()}
    return out - {room(path)}


def test_the_numerical_packages_import_no_pipeline_library():
    code = ("import importlib, pkgutil, sys\n"
            f"for pkg in {NUMERICAL!r}:\n"
            "    m = importlib.import_module('eelrom.' + pkg)\n"
            "    for info in pkgutil.iter_modules(m.__path__):\n"
            "        importlib.import_module(f'eelrom.{pkg}.{info.name}')\n"
            "print(sorted(k for k in ('pydantic', 'zarr', 'dask', 'typer', 'gmsh') if k in sys.modules))\n"
            "print(sorted({k.split('.')[1] for k in sys.modules if k.startswith('eelrom.')}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0] == "[]", out[0]
    assert set(eval(out[1])) <= {*NUMERICAL, "errors"}, out[1]


def test_imports_run_down_the_layers():
    level = {name: i for i, names in enumerate(LAYERS) for name in names}
    files = [p for p in PACKAGE.rglob("*.py") if room(p) != "__init__"]
    assert {room(p) for p in files} <= set(level), {room(p) for p in files} - set(level)
    upward = [f"{p.relative_to(ROOT)} imports {r}" for p in files for r in imported_rooms(p)
              if level[r] >= level[room(p)]]
    assert not upward, "\n".join(upward)


def test_no_class_name_is_defined_twice():
    where = defaultdict(list)
    for p in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ClassDef):
                where[node.name].append(str(p.relative_to(ROOT)))
    assert not {k: v for k, v in where.items() if len(v) > 1}


def test_no_function_is_longer_than_60_lines_outside_the_compiled_kernels():
    long = []
    for p in PACKAGE.rglob("*.py"):
        if p.name == "kernels.py":
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                body = node.body[1:] if ast.get_docstring(node) is not None else node.body
                if body and body[-1].end_lineno - body[0].lineno + 1 > 60:
                    long.append(f"{p.relative_to(ROOT)}:{node.lineno} {node.name}")
    assert not long, "\n".join(long)


def test_every_public_function_of_the_numerical_packages_says_what_it_returns():
    missing = []
    for pkg in NUMERICAL:
        for p in (PACKAGE / pkg).rglob("*.py"):
            tree = ast.parse(p.read_text())
            scopes = [(None, tree.body)] + [(n.name, n.body) for n in tree.body
                                            if isinstance(n, ast.ClassDef) and not n.name.startswith("_")]
            for owner, body in scopes:
                for fn in body:
                    if not isinstance(fn, ast.FunctionDef) or fn.name.startswith("_"):
                        continue
                    if any("njit" in ast.unparse(d) or ast.unparse(d) == "property" for d in fn.decorator_list):
                        continue
                    returns = any(isinstance(n, ast.Return) and n.value is not None for n in ast.walk(fn))
                    if returns and "Returns\n-------" not in (ast.get_docstring(fn) or ""):
                        missing.append(f"{p.relative_to(ROOT)}:{fn.lineno} {owner + '.' if owner else ''}{fn.name}")
    assert not missing, "\n".join(missing)


#: how a page would tell the code's history instead of what it does
HISTORY = re.compile(r"\b(previously|formerly|this tree|earlier version|the old (code|version)|was changed|"
                     r"as .{0,40} rule did)\b", re.I)
#: a git revision: 7 to 12 or 40 hex digits with a letter and a digit among them (an artifact key has 16)
REVISION = re.compile(r"(?<![\w.#-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])([0-9a-f]{7,12}|[0-9a-f]{40})(?![\w.-])")


def test_the_docs_name_no_git_revision_and_tell_no_history():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "docs" / "api" / "index.rst"]
    found = [f"{p.relative_to(ROOT)}:{i}: {m.group(0)!r}" for p in pages
             for i, line in enumerate(p.read_text().splitlines(), 1)
             for m in (*HISTORY.finditer(line), *REVISION.finditer(line))]
    assert not found, "\n".join(found)
    assert REVISION.search("against 2bb2012 and 3c8df64a") and not REVISION.search("e_y 62997535.331, 1e-10, key 9e7875ef322034a2")
    assert HISTORY.search("as a stability-only rule did") and HISTORY.search("this tree against REV")


def test_the_tiny_plans_artifact_keys_are_the_ones_its_stores_hold():
    """A key follows from a stage's name, schema, config and upstream keys alone: moving code between
    modules changes none. A change of this digest invalidates every store; state it where it happens."""
    import hashlib

    from eelrom import stages
    from eelrom.config import load_plan

    plan = load_plan(ROOT / "pipelines" / "tiny.yaml")
    keys = [j.ref.key for s in ("mesh", "simulate", "train", "estimate", "control")
            for jobs in stages.stage_jobs(plan, s).values() for j in jobs]
    assert len(keys) == 31  # 28 artifacts and a check run per controller
    assert hashlib.sha256(" ".join(keys).encode()).hexdigest()[:16] == "da4c71ba722b0071"


def test_every_stage_runner_says_what_it_makes():
    from eelrom.stages import RUNNERS

    assert not [name for name, runner in RUNNERS.items() if not (runner.__doc__ or "").strip()]
