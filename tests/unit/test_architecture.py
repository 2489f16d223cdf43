"""The layers of the package, checked from its source (no import is executed).

Every module's imports are read with ``ast`` (imports under ``if TYPE_CHECKING:`` are type hints
only and do not count). The rules (README, "Architecture"):

* no import cycle between modules of delta_twin;
* layers import only downward: core < effects < plant < io < twin < testing < study < cli, ros;
* nothing outside ``delta_twin/ros/`` imports rclpy or a ROS message package;
* no private module of a dependency (a dotted name with a part starting with ``_``) is imported;
* nothing at runtime imports the test fixtures (``delta_twin.testing``) below the study layer.
"""
import ast
from pathlib import Path


ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "delta_twin"
LAYERS = ["core", "effects", "plant", "io", "twin", "testing", "study", "cli", "ros"]
RANK = {name: i for i, name in enumerate(LAYERS)}
# cli and ros sit side by side on top: neither may import the other
TOP = {"cli", "ros"}
ROS_PACKAGES = ("rclpy", "rosidl_runtime_py", "rcl_interfaces", "sensor_msgs", "geometry_msgs", "std_msgs",
                "trajectory_msgs", "diagnostic_msgs", "rosgraph_msgs", "builtin_interfaces", "visualization_msgs",
                "foxglove")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports_of(path: Path, me: str | None = None) -> list[tuple[str, int]]:
    """(absolute module name, line) of every runtime import in a file (relative ones resolved)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = me or module_name(path)
    package = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    found = []

    def visit(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit_node(sub)
                continue
            visit_node(child)

    def visit_node(child):
        if isinstance(child, ast.Import):
            found.extend((alias.name, child.lineno) for alias in child.names)
        elif isinstance(child, ast.ImportFrom):
            if child.level:
                base = package.split(".")
                base = base[: len(base) - (child.level - 1)]
                mod = ".".join(base + ([child.module] if child.module else []))
            else:
                mod = child.module or ""
            found.append((mod, child.lineno))
            # "from pkg import name" may name a submodule
            for alias in child.names:
                found.append((f"{mod}.{alias.name}", child.lineno))
        visit(child)

    visit(tree)
    return found


MODULES = {module_name(p): p for p in PACKAGE.rglob("*.py")}


def internal_graph() -> dict[str, set[str]]:
    graph = {}
    for name, path in MODULES.items():
        deps = set()
        for mod, _line in imports_of(path):
            if mod in MODULES and mod != name:
                deps.add(mod)
        graph[name] = deps
    return graph


def layer_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in RANK else None


def test_the_package_has_the_layers_and_nothing_flat():
    flat = sorted(p.name for p in PACKAGE.glob("*.py") if p.name not in ("__init__.py", "__main__.py"))
    assert flat == [], f"modules outside the layers: {flat}"
    for layer in LAYERS:
        assert (PACKAGE / layer / "__init__.py").is_file(), f"missing layer {layer}/"


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed graph (as a closed path), None when it has none."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(node):
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                return stack[stack.index(dep):] + [dep]
            if dep not in state:
                found = dfs(dep)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = dfs(node)
            if found:
                return found
    return None


def test_no_import_cycle():
    cycle = find_cycle(internal_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_layers_import_downward_only():
    wrong = []
    for name, path in MODULES.items():
        mine = layer_of(name)
        if mine is None:
            continue
        for mod, line in imports_of(path):
            theirs = layer_of(mod) if mod.startswith("delta_twin.") else None
            if theirs is None or theirs == mine:
                continue
            upward = RANK[theirs] > RANK[mine]
            across_top = mine in TOP and theirs in TOP
            if upward or across_top:
                wrong.append(f"{path.relative_to(ROOT)}:{line} ({mine}) imports {mod} ({theirs})")
    assert not wrong, "imports against the layers:\n" + "\n".join(sorted(set(wrong)))


def test_only_the_ros_layer_imports_ros():
    wrong = []
    for name, path in MODULES.items():
        if layer_of(name) == "ros" and not name.endswith("ros.env") and name != "delta_twin.ros":
            continue
        for mod, line in imports_of(path):
            if mod.split(".")[0] in ROS_PACKAGES:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {mod}")
    assert not wrong, "ROS imported outside delta_twin/ros/ node modules:\n" + "\n".join(wrong)


def test_no_private_module_of_a_dependency():
    wrong = []
    local = {p.stem for p in (ROOT / "tests").rglob("*.py")}       # the tests' own helper modules
    for path in list(MODULES.values()) + list((ROOT / "tests").rglob("*.py")):
        for mod, line in imports_of(path):
            if mod.startswith(("delta_twin", "__future__")) or not mod or mod.split(".")[0] in local:
                continue
            parts = mod.split(".")
            # "from pkg import _name" of a function is as private as a module: flag both
            if any(p.startswith("_") for p in parts):
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {mod}")
    assert not wrong, "private modules of dependencies imported:\n" + "\n".join(wrong)


def test_the_checker_sees_cycles_type_hints_and_private_modules(tmp_path):
    """The walker itself, on planted cases (so that a passing test means something)."""
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    fake = tmp_path / "fake.py"
    fake.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import rclpy\n"
                    "import mcap_ros2._dynamic\nfrom ..plant import loop\n")
    mods = [m for m, _ in imports_of(fake, me="delta_twin.core.fake")]
    assert "rclpy" not in mods                           # a type hint only
    assert "mcap_ros2._dynamic" in mods                  # would be flagged as private
    assert "delta_twin.plant.loop" in mods               # relative import resolved: core -> plant, upward
    assert RANK[layer_of("delta_twin.plant.loop")] > RANK[layer_of("delta_twin.core.fake")]
