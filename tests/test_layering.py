"""The architecture as the imports have it (every `import`, those inside functions
too): the layers point one way (twin <- teleop <- endolift), and inside a layer the
rooms (subpackages, and the modules at a layer's top) import each other without
cycles."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("twin", "teleop", "endolift")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    """module -> the modules of ours it imports (package names resolved to modules
    where the imported name is a module)."""
    modules = {_module_name(p): p for layer in LAYERS for p in (ROOT / layer).rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module)
                found |= {f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in modules}
        graph[name] = {m for m in found if m.split(".")[0] in LAYERS}
    return graph


def _room(module: str) -> str:
    """twin.phantoms.shapes -> twin.phantoms; teleop.control_loop -> teleop.control_loop."""
    parts = module.split(".")
    if len(parts) >= 2 and (ROOT / parts[0] / parts[1]).is_dir():
        return ".".join(parts[:2])
    return module


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    state, stack = {}, []

    def visit(n):
        state[n] = "open"
        stack.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == "open":
                return stack[stack.index(m):] + [m]
            if m not in state and (found := visit(m)):
                return found
        state[n] = "done"
        stack.pop()
        return None

    for n in sorted(edges):
        if n not in state and (found := visit(n)):
            return found
    return None


def test_layers_point_one_way():
    graph = _imports()
    for module, deps in graph.items():
        layer = module.split(".")[0]
        above = LAYERS[LAYERS.index(layer) + 1:]
        bad = sorted(d for d in deps if d.split(".")[0] in above)
        assert not bad, f"{module} (layer {layer}) imports a layer above it: {bad}"


def test_no_import_cycles_between_rooms():
    graph = _imports()
    rooms: dict[str, set[str]] = {}
    for module, deps in graph.items():
        a = _room(module)
        rooms.setdefault(a, set()).update(b for b in map(_room, deps) if b != a and not a.startswith(b + "."))
    # a package's own __init__ (the layer itself) is not a room of its own
    for layer in LAYERS:
        rooms.pop(layer, None)
        for deps in rooms.values():
            deps.discard(layer)
    assert _cycle(rooms) is None, f"import cycle between rooms: {' -> '.join(_cycle(rooms))}"


def test_the_check_sees_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
