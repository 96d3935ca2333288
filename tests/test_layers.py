"""The layers of the project (README "Layout"), checked over every Python file of the repository:

    floor 0  fmus.pmp_model, fmus.pmp_dcp   shipped inside FMUs: relative imports only
    floor 1  fmus.wrappers, fmus.build      the FMUs
    floor 2  cosim                          the master (any FMU)
    floor 3  engine, identification, rig
    floor 4  pmp                            the command line and the paper's experiments
    floor 5  scenarios, benchmarks, tests   scripts and checks on top; nothing imports them

- no module imports one on a higher floor (imports inside functions count too);
- no import cycle between modules;
- an import inside a function body has a comment saying why (on its line or the line above),
  as issue 7 asks (tests are exempt: a test may import what it exercises where it does).
"""
import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SKIP = {".venv", ".git", "build", "results", "runs", "pipeline", "sweep", "__pycache__"}
FLOORS = [("fmus.pmp_model", 0), ("fmus.pmp_dcp", 0), ("fmus", 1), ("cosim", 2), ("engine", 3),
          ("identification", 3), ("rig", 3), ("pmp", 4), ("scenarios", 5), ("benchmarks", 5),
          ("tests", 5)]
SHIPPED = ("fmus.pmp_model", "fmus.pmp_dcp")  # top-level packages inside the FMUs


def _files():
    for p in sorted(REPO.rglob("*.py")):
        rel = p.relative_to(REPO)
        if not SKIP.intersection(rel.parts) and rel.parts[0] in {f.split(".")[0] for f, _ in FLOORS}:
            yield rel


def _module(rel):
    parts = list(rel.with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module(rel): rel for rel in _files()}


def _known(name):
    """The repository module an imported name refers to (the longest known prefix), or None.
    Inside an FMU the shipped packages and the wrapper glue are top-level (pmp_model, ...)."""
    for alias, real in (("pmp_model", "fmus.pmp_model"), ("pmp_dcp", "fmus.pmp_dcp")):
        if name == alias or name.startswith(alias + "."):
            name = real + name[len(alias):]
    if f"fmus.wrappers.{name}" in MODULES:
        name = f"fmus.wrappers.{name}"
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in MODULES:
            return ".".join(parts[:n])
    return None


def _floor(module):
    return next(f for prefix, f in FLOORS if module == prefix or module.startswith(prefix + "."))


def _imports(module):
    """[(imported repository module, line, inside a function, has a comment)] of one module."""
    rel = MODULES[module]
    lines = (REPO / rel).read_text(encoding="utf-8").splitlines()
    tree = ast.parse("\n".join(lines), filename=str(rel))
    package = module if rel.name == "__init__.py" else module.rpartition(".")[0]
    in_function = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                   for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            # `from pkg import sub` imports the submodule; `from pkg import name`, the package
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                     for a in node.names]
        else:
            continue
        here = lines[node.lineno - 1]
        above = lines[node.lineno - 2].strip() if node.lineno > 1 else ""
        commented = "#" in here or above.startswith("#")
        targets = {t for t in map(_known, names) if t and t != module}
        for target in targets or {names[0]}:  # a module outside the repository: its own name
            out.append((target, node.lineno, id(node) in in_function, commented))
    return out


IMPORTS = {m: _imports(m) for m in MODULES}
GRAPH = {m: [e for e in edges if e[0] in MODULES] for m, edges in IMPORTS.items()}


def test_the_checker_sees_the_whole_repository():
    for m in ("fmus.pmp_model.bouc_wen", "fmus.build", "cosim.master", "identification.fit",
              "pmp.cli", "pmp.experiments", "scenarios.generate", "tests.test_layers"):
        assert m in MODULES, m
    assert ("pmp.experiments", ) == tuple(t for t, *_ in GRAPH["pmp.paper"] if t == "pmp.experiments")


def test_no_module_imports_a_higher_floor():
    ups = [f"{MODULES[m]}:{line}: {m} (floor {_floor(m)}) imports {t} (floor {_floor(t)})"
           for m, edges in GRAPH.items() for t, line, *_ in edges if _floor(t) > _floor(m)]
    assert not ups, "\n".join(ups)


def test_shipped_packages_import_only_themselves():
    out = [f"{MODULES[m]}:{line}: imports {t}" for m, edges in GRAPH.items() for t, line, *_ in edges
           for pkg in SHIPPED if m.startswith(pkg) and not t.startswith(pkg)]
    assert not out, "\n".join(out)


def test_nothing_imports_the_scenarios_folder():
    out = [f"{MODULES[m]}:{line}: imports {t}" for m, edges in GRAPH.items()
           for t, line, *_ in edges if t.split(".")[0] == "scenarios"]
    assert not out, "\n".join(out)


def _cycles(edges):
    """The import cycles of a graph {module: [imported modules]}, each as "a -> b -> a"."""
    state, stack, cycles = {}, [], []

    def visit(m):  # depth-first search; a grey node met again closes a cycle
        state[m] = "grey"
        stack.append(m)
        for t in edges.get(m, ()):
            if state.get(t) == "grey":
                cycles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = "black"

    for m in sorted(edges):
        if m not in state:
            visit(m)
    return cycles


def test_no_import_cycles():
    cycles = _cycles({m: sorted({t for t, *_ in e}) for m, e in GRAPH.items()})
    assert not cycles, "\n".join(cycles)


def test_every_import_inside_a_function_says_why():
    hidden = sorted({f"{MODULES[m]}:{line}: import of {t} inside a function without a comment"
                     for m, edges in IMPORTS.items() if not m.startswith("tests")
                     for t, line, in_function, commented in edges if in_function and not commented})
    assert not hidden, "\n".join(hidden)


def test_the_checker_finds_a_cycle_and_an_upward_import():
    # the checks above would pass on a checker that sees nothing: show they can fail
    assert _cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == ["a -> b -> c -> a"]
    assert _cycles({"a": ["b", "c"], "b": ["c"], "c": []}) == []
    assert any(t == "cosim.errors" for t, *_ in GRAPH["cosim.cli"])
    assert _floor("identification.cli") > _floor("cosim.cli") > _floor("fmus.build")
    assert _floor("fmus.pmp_model.plant") == 0 and _floor("fmus.wrappers.pmp_fmi_glue") == 1
    assert _known("pmp_model.bouc_wen") == "fmus.pmp_model.bouc_wen"
    assert _known("numpy") is None
