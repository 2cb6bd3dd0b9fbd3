"""The house rules, checked on the source (docs/architecture.md): no import cycles between
modules, each stage imports only the stages before it (``decoder/`` never imports GL,
``render/`` or ``encoder/``), and no module imports another module's ``_private``
names.  Every import counts, including those inside functions."""
from __future__ import annotations

import ast
import importlib.util
import os
import sys
from dataclasses import dataclass, field

import pytest

#: Which project packages each stage may import (besides itself and the standard library),
#: and which third-party packages.  The order is the pipeline's: a stage imports only
#: stages before it.
D = "mpeg4face.decoder"
#: errors, limits, safe reading and atomic writing: every stage may use them
BASE = (f"{D}.errors", f"{D}.limits", f"{D}.reading", f"{D}.atomic")
STAGES = {
    f"{D}.errors": ((), ()),
    f"{D}.limits": ((), ()),
    f"{D}.reading": ((f"{D}.errors",), ("numpy",)),
    f"{D}.atomic": ((f"{D}.errors",), ()),
    f"{D}.face": (BASE, ("numpy", "scipy")),
    f"{D}.stream": (BASE + (f"{D}.face",), ("numpy",)),
    f"{D}.fdp": (BASE + (f"{D}.face",), ("numpy", "PIL")),
    f"{D}.personalise": (BASE + (f"{D}.face", f"{D}.fdp"), ("numpy", "scipy", "PIL")),
    f"{D}.session": ((D,), ("numpy",)),
    f"{D}.receiver": ((D,), ("numpy",)),
    # worker processes for FDP checks and personalisation (its jobs call the stages)
    f"{D}.workers": ((D,), ("numpy", "scipy", "PIL")),
    D: ((), ()),                                   # decoder/__init__.py
    # the tracker's MediaPipe and OpenCV come with the [track] extra (imported lazily)
    "mpeg4face.encoder": ((D,), ("numpy", "scipy", "PIL", "mediapipe", "cv2", "pythonosc")),
    "mpeg4face.render": ((D, "mpeg4face.shaders"), ("numpy", "moderngl", "glfw", "pyrr", "PIL")),
    # the network edge: asyncio, websockets and NATS; messages decoded through decoder/
    "mpeg4face.net": ((D,), ("websockets", "nats")),
    "mpeg4face.shaders": ((), ()),
    # the command line, the benchmark and audio I/O sit on top of everything
    "mpeg4face": (("mpeg4face",), ("numpy", "scipy", "PIL", "sounddevice", "fast_simplification", "websockets",
                                    "pygltflib", "pythonosc")),
}


@dataclass
class Import:
    importer: str
    line: int
    target: str                     # the absolute module (or package) named
    names: tuple = ()               # names taken from it (``from target import a, b``)
    private: list = field(default_factory=list)


def project_modules(root_package: str = "mpeg4face") -> dict[str, str]:
    """Module name -> source file, for the installed project (every sub-package)."""
    spec = importlib.util.find_spec(root_package)
    out: dict[str, str] = {}
    todo = [(root_package, list(spec.submodule_search_locations))]
    while todo:
        pkg, dirs = todo.pop()
        for d in dirs:
            out[pkg] = os.path.join(d, "__init__.py")
            for entry in sorted(os.listdir(d)):
                path = os.path.join(d, entry)
                if entry.endswith(".py") and entry != "__init__.py":
                    out[f"{pkg}.{entry[:-3]}"] = path
                elif os.path.isfile(os.path.join(path, "__init__.py")):
                    todo.append((f"{pkg}.{entry}", [path]))
        if pkg == root_package:     # the sub-packages installed from other folders (decoder/, ...)
            for sub in ("decoder", "encoder", "render", "shaders"):
                s = importlib.util.find_spec(f"{root_package}.{sub}")
                if s is not None and f"{root_package}.{sub}" not in out:
                    todo.append((f"{root_package}.{sub}", list(s.submodule_search_locations)))
    return out


def imports_of(module: str, path: str, modules: dict[str, str]) -> list[Import]:
    """Every import statement of one module (module level and inside functions), with
    relative imports resolved and ``from package import submodule`` told apart."""
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    is_package = path.endswith("__init__.py")
    bound: dict[str, str] = {}      # local name -> module it is bound to (for attribute checks)
    out: list[Import] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                out.append(Import(module, node.lineno, a.name,
                                  private=[p for p in a.name.split(".")[1:] if _is_private(p)]))
                bound[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = module.split(".")
                if not is_package:
                    parts = parts[:-1]
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base == "__future__":
                continue
            plain = []
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in modules:
                    out.append(Import(module, node.lineno, sub))
                    bound[a.asname or a.name] = sub
                else:
                    plain.append(a.name)
            if plain or not node.names:
                out.append(Import(module, node.lineno, base, tuple(plain),
                                  private=[n for n in plain if _is_private(n)]))
    # ``module._name`` on a name bound to an imported module
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in bound
                and _is_private(node.attr)):
            out.append(Import(module, node.lineno, bound[node.value.id], private=[node.attr]))
    return out


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def import_graph(modules: dict[str, str]) -> tuple[dict[str, set[str]], list[Import]]:
    """Module -> the project modules it imports; and every import found."""
    graph: dict[str, set[str]] = {m: set() for m in modules}
    every: list[Import] = []
    for m, path in modules.items():
        for imp in imports_of(m, path, modules):
            every.append(imp)
            if imp.target in modules and imp.target != m:
                graph[m].add(imp.target)
    return graph, every


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        found.append(sorted(comp))
    return found


def stage_of(module: str) -> str:
    best = ""
    for s in STAGES:
        if (module == s or module.startswith(s + ".")) and len(s) > len(best):
            best = s
    return best


def layer_violations(every: list[Import], modules: dict[str, str]) -> list[str]:
    bad = []
    for imp in every:
        stage = stage_of(imp.importer)
        allowed_project, allowed_third = STAGES[stage]
        top = imp.target.split(".")[0]
        if imp.target.startswith("mpeg4face"):
            target_stage = stage_of(imp.target)
            ok = (target_stage == stage or imp.target == stage
                  or any(imp.target == a or imp.target.startswith(a + ".") for a in allowed_project))
            if stage == D and imp.target == D:
                ok = True
            if not ok:
                bad.append(f"{imp.importer} (line {imp.line}) imports {imp.target}: {stage} may import only "
                           f"{', '.join(allowed_project) or 'the standard library'}")
        elif top not in sys.stdlib_module_names and top not in allowed_third:
            bad.append(f"{imp.importer} (line {imp.line}) imports {imp.target}: {stage} may use only "
                       f"{', '.join(allowed_third) or 'the standard library'} outside the project")
    return bad


def private_violations(every: list[Import]) -> list[str]:
    return [f"{imp.importer} (line {imp.line}) takes {', '.join(imp.private)} from {imp.target}"
            for imp in every if imp.private and imp.target != imp.importer]


@pytest.fixture(scope="module")
def project():
    modules = project_modules()
    graph, every = import_graph(modules)
    return modules, graph, every


def test_the_checker_sees_every_stage(project):
    modules, graph, _ = project
    for pkg in (f"{D}.face", f"{D}.stream", f"{D}.fdp", f"{D}.personalise", "mpeg4face.encoder",
                "mpeg4face.render", "mpeg4face.cli"):
        assert pkg in modules and any(m.startswith(pkg + ".") for m in modules), pkg
    assert f"{D}.face.tables" in graph[f"{D}.stream.bitstream"]          # a module-level import
    assert f"{D}.personalise.calibration" in graph[f"{D}.personalise.pipeline"]
    assert all(stage_of(m) for m in modules), [m for m in modules if not stage_of(m)]


def test_no_import_cycles(project):
    _, graph, _ = project
    assert cycles(graph) == []


def test_each_stage_imports_only_the_stages_before_it(project):
    modules, _, every = project
    assert layer_violations(every, modules) == []


def test_no_module_imports_another_modules_private_names(project):
    _, _, every = project
    assert private_violations(every) == []


def test_the_checks_fail_on_a_cycle_a_gl_import_and_a_private_name(tmp_path):
    """The checker itself: a small fake package with one of each fault."""
    pkg = tmp_path / "mpeg4face" / "decoder"
    (pkg / "face").mkdir(parents=True)
    (tmp_path / "mpeg4face" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "face" / "__init__.py").write_text("")
    (pkg / "face" / "a.py").write_text("from . import b\n")
    (pkg / "face" / "b.py").write_text("def f():\n    from .a import _helper\n    import moderngl\n"
                                       "    from ...render import scene\n    from . import a\n    return a._x\n")
    modules = {"mpeg4face": str(tmp_path / "mpeg4face" / "__init__.py"), D: str(pkg / "__init__.py"),
               f"{D}.face": str(pkg / "face" / "__init__.py"), f"{D}.face.a": str(pkg / "face" / "a.py"),
               f"{D}.face.b": str(pkg / "face" / "b.py")}
    graph, every = import_graph(modules)
    assert cycles(graph) == [[f"{D}.face.a", f"{D}.face.b"]]
    layers = layer_violations(every, modules)
    assert any("imports moderngl" in v for v in layers) and any("imports mpeg4face.render" in v for v in layers)
    private = private_violations(every)
    assert any("_helper" in v for v in private) and any("_x" in v for v in private)
