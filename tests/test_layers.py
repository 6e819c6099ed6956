"""The host package's layers import only downward, and no module imports itself round a circle.

Every ``import`` / ``from ... import`` of a ``host`` module in every file of ``host/`` counts,
including the ones inside functions (a lazy import is still a dependency: it only defers it).
The layers and what each may import (besides itself) are the table below; the README's
"Layout" section describes the same tree.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

HOST = Path(__file__).resolve().parents[1] / "host"

#: layer -> the layers it may import (besides its own)
ALLOWED = {
    "core": set(),                                   # host.errors, host.fileio, host/__init__
    "protocol": {"core"},                            # DBC, codec, framing, buses, enums
    "sense": {"core"},                               # marker detection in camera images
    "hil_sim": {"core", "sense"},                    # the plant: robot files, schema, simulator
    "learn": {"core"},                               # datasets and estimators: no simulator
    "control": {"core", "learn"},                    # controllers only
    "codegen": {"core", "learn", "control"},         # artifact -> header and checks
    "target": {"core", "protocol", "codegen"},       # firmware link, fw_emu, flashing
    "loop": {"core", "protocol", "sense", "hil_sim", "learn", "control", "codegen", "target"},
    "experiments": {"core", "protocol", "sense", "hil_sim", "learn", "control", "codegen", "target", "loop"},
    "sweep": {"core", "protocol", "sense", "hil_sim", "learn", "control", "codegen", "target", "loop",
              "experiments"},                       # sweeps of runs and fits on Ray
    "commands": {"core", "protocol", "sense", "hil_sim", "learn", "control", "codegen", "target", "loop",
                 "experiments", "sweep"},           # the command handlers, host.bench
    "top": {"core", "protocol", "sense", "hil_sim", "learn", "control", "codegen", "target", "loop",
            "experiments", "sweep", "commands"},      # host.cli: argument parsing and dispatch
}
CORE = {"host", "host.errors", "host.fileio", "host.jsonout", "host.plots"}
TOP = {"host.cli"}
#: modules outside a layer's folder: the benchmarks serve the bench command
OTHER = {"host.bench": "commands"}


def layer_of(module: str) -> str:
    if module in CORE:
        return "core"
    if module in TOP:
        return "top"
    if module in OTHER:
        return OTHER[module]
    parts = module.split(".")
    if len(parts) >= 2 and parts[1] in ALLOWED:
        return parts[1]
    raise AssertionError(f"{module} is in no layer: add its package to ALLOWED in {Path(__file__).name}")


def module_name(path: Path) -> str:
    rel = path.relative_to(HOST.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def host_imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported host module) of every import in the file; ``from host.x import y`` counts
    as an import of host.x.y when that is a module, else of host.x."""
    mod = module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "host"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "host":
                continue
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((node.lineno, sub if _is_module(sub) else target))
    return out


def _is_module(name: str) -> bool:
    p = HOST.parent.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def graph() -> dict[str, list[tuple[int, str]]]:
    return {module_name(p): host_imports(p) for p in sorted(HOST.rglob("*.py"))}


def test_every_module_is_in_a_layer():
    for mod in graph():
        layer_of(mod)


def test_imports_only_go_down():
    bad = []
    for mod, imports in graph().items():
        lay = layer_of(mod)
        for line, target in imports:
            tl = layer_of(target)
            if tl != lay and tl not in ALLOWED[lay]:
                bad.append(f"{mod}:{line} ({lay}) imports {target} ({tl})")
    assert not bad, "imports from a lower layer to a higher one:\n  " + "\n  ".join(bad)


def test_no_circle_of_imports():
    g = {m: sorted({t for _, t in imps if t != m}) for m, imps in graph().items()}
    # a package's __init__ importing its own submodules is not a circle back through the package
    for m, targets in g.items():
        g[m] = [t for t in targets if not t.startswith(m + ".")]
    state: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        stack.append(m)
        for t in g.get(m, []):
            if state.get(t) == 1:
                cycles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t, stack)
        stack.pop()
        state[m] = 2

    for m in g:
        if m not in state:
            visit(m, [])
    assert not cycles, "circles of imports:\n  " + "\n  ".join(cycles)


@pytest.mark.parametrize("rule", [("learn", "hil_sim"), ("control", "hil_sim"), ("control", "loop"),
                                  ("hil_sim", "loop"), ("hil_sim", "target"), ("protocol", "target")])
def test_the_rules_the_issue_names(rule):
    """Stated on their own: learn imports no simulator, controllers no plant or loop, the plant no
    firmware, the wire no firmware link (each follows from ALLOWED; this keeps them if it changes)."""
    lower, upper = rule
    assert upper not in ALLOWED[lower]


def test_the_checker_sees_a_violation(tmp_path):
    """The walker finds an upward import inside a function and a relative one (so the tests above
    can fail)."""
    pkg = tmp_path / "host" / "learn"
    pkg.mkdir(parents=True)
    (tmp_path / "host" / "__init__.py").write_text("")
    (tmp_path / "host" / "hil_sim").mkdir()
    (tmp_path / "host" / "hil_sim" / "__init__.py").write_text("")
    (tmp_path / "host" / "hil_sim" / "chain.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from host.hil_sim.chain import X\n")
    (pkg / "b.py").write_text("from ..hil_sim import chain\n")
    globals()["HOST"] = tmp_path / "host"
    try:
        g = graph()
        assert (2, "host.hil_sim.chain") in g["host.learn.a"]
        assert (1, "host.hil_sim.chain") in g["host.learn.b"]
        with pytest.raises(AssertionError, match="host.learn.a:2 .learn. imports host.hil_sim.chain"):
            test_imports_only_go_down()
    finally:
        globals()["HOST"] = Path(__file__).resolve().parents[1] / "host"
