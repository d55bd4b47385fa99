"""The import layers of aydiv (docs/ARCHITECTURE.md, "Layers"), as data for `test_layers.py`.

`LAYERS` runs from the bottom up; each layer lists components (module prefixes, the longest
matching prefix wins). A module may import its own component and any component of a lower
layer, never one of its own layer or above. `aydiv_stages` (the built-in stages) sits just
above the framework's building blocks: stages import the framework, the framework never
imports a stage (it finds them through the registry).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

LAYERS: list[tuple[str, list[str]]] = [
    ("base", ["aydiv_cli.procs", "aydiv_cli.stale_temps", "aydiv_cli.startup_gc"]),
    (
        "errors and atomic files",
        ["aydiv_cli.errors", "aydiv_cli.atomic", "aydiv_cli.content_hash", "aydiv_cli"],
    ),
    ("progress lines", ["aydiv_cli.plain_progress"]),
    (
        "primitives",
        [
            "aydiv_cli.console",
            "aydiv_cli.geometry",
            "aydiv_cli.registry",
            "aydiv_cli.checkpoint",
            "aydiv_cli.predictions",
            "aydiv_cli.device",
            "aydiv_cli.rundir",
            "aydiv_cli.depthmap",
            "aydiv_cli.safe_names",
            "aydiv_cli.cpu",
            "aydiv_cli.depth_colours",
            "aydiv_cli.png",
        ],
    ),
    ("frames and stage specs", ["aydiv_cli.frames", "aydiv_cli.config"]),
    ("cache and value checks", ["aydiv_cli.cache", "aydiv_cli.validate"]),
    ("contracts", ["aydiv_cli.contracts"]),
    (
        "building blocks",
        [
            "aydiv_cli.model",
            "aydiv_cli.depth",
            "aydiv_cli.metrics",
            "aydiv_cli.sources",
            "aydiv_cli.synth",
            "aydiv_cli.viz",
            "aydiv_cli.boxfusion",
            "aydiv_cli.convert_outcome",
        ],
    ),
    ("box-fusion users", ["aydiv_cli.views", "aydiv_cli.ensemble"]),
    ("run environment", ["aydiv_cli.environment"]),
    ("testing", ["aydiv_cli.testing"]),
    ("stages", ["aydiv_stages"]),
    ("section configs", ["aydiv_cli.data.config", "aydiv_cli.train.config"]),
    ("preset", ["aydiv_cli.preset"]),
    ("depth inputs", ["aydiv_cli.depth.maps"]),
    ("samples", ["aydiv_cli.model.batch"]),
    ("data", ["aydiv_cli.data"]),
    ("detector", ["aydiv_cli.model.detector"]),
    ("detector builder", ["aydiv_cli.model.build"]),
    (
        "work on a cache",
        ["aydiv_cli.convert", "aydiv_cli.predict", "aydiv_cli.evaluate", "aydiv_cli.show"],
    ),
    ("test-time augmentation", ["aydiv_cli.tta"]),
    ("depth jobs", ["aydiv_cli.depth.build", "aydiv_cli.depth.evaluate", "aydiv_cli.depth.train"]),
    ("training", ["aydiv_cli.train"]),
    ("inference", ["aydiv_cli.infer"]),
    ("submissions", ["aydiv_cli.submission"]),
    ("output formats", ["aydiv_cli.outputs"]),
    ("ablation", ["aydiv_cli.ablate"]),
    ("cli", ["aydiv_cli.cli"]),
    ("entry point", ["aydiv_cli.__main__"]),
]

ROOTS = {"aydiv_cli": "src/aydiv_cli", "aydiv_stages": "stages"}
LAYER_OF = {c: i for i, (_, components) in enumerate(LAYERS) for c in components}


@dataclass(frozen=True)
class Violation:
    path: str
    line: int
    module: str
    imported: str
    why: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.module} imports {self.imported} ({self.why})"


def component(module: str) -> str | None:
    """The component a module belongs to: the longest matching prefix (the root exactly)."""
    matches = [
        c for c in LAYER_OF if module == c or (c != "aydiv_cli" and module.startswith(c + "."))
    ]
    return max(matches, key=len, default=None)


def _type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def imports(source: str) -> list[tuple[str, int]]:
    """(module, line) of every absolute import, at any depth (functions, methods, try blocks),
    except annotation-only ones under `if TYPE_CHECKING:`. `from a.b import c` yields `a.b`
    and `a.b.c` (c may be a submodule)."""
    out: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _type_checking(child):
                for sub in child.orelse:
                    visit(sub)
                continue
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                out.append((child.module, child.lineno))
                out.extend((f"{child.module}.{a.name}", child.lineno) for a in child.names)
            visit(child)

    visit(ast.parse(source))
    return [(m, n) for m, n in out if m.split(".")[0] in ROOTS]


def module_name(root: str, path: Path, base: Path) -> str:
    parts = path.relative_to(base).with_suffix("").parts
    names = [root, *parts[:-1]] + ([] if parts[-1] == "__init__" else [parts[-1]])
    return ".".join(names)


def check_module(module: str, source: str, path: str = "<source>") -> list[Violation]:
    """Upward or sideways imports of one module (its own component and lower layers are fine)."""
    own = component(module)
    if own is None:
        return [Violation(path, 0, module, "-", "the module is in no layer of LAYERS")]
    found = []
    for imported, line in imports(source):
        target = component(imported)
        if target is None or target == own:
            continue
        if module.startswith("aydiv_cli") and imported.startswith("aydiv_stages"):
            found.append(Violation(path, line, module, imported, "the framework imports a stage"))
        elif LAYER_OF[target] >= LAYER_OF[own]:
            a, b = LAYERS[LAYER_OF[own]][0], LAYERS[LAYER_OF[target]][0]
            found.append(Violation(path, line, module, imported, f"layer {a!r} -> {b!r}"))
    return found


def check_tree(repo: Path) -> list[Violation]:
    """Every module under the roots; a module is also charged with the imports of its parent
    packages' `__init__`, which run whenever it is imported."""
    sources: dict[str, tuple[str, str]] = {}
    for root, rel in ROOTS.items():
        base = repo / rel
        for path in sorted(base.rglob("*.py")):
            sources[module_name(root, path, base)] = (path.read_text(), str(path.relative_to(repo)))
    found = []
    for module, (source, path) in sources.items():
        found += check_module(module, source, path)
        if component(module) is None:
            continue
        parts = module.split(".")
        for i in range(1, len(parts)):
            parent = ".".join(parts[:i])
            if parent in sources and parent != module:
                init_source, init_path = sources[parent]
                for v in check_module(module, init_source, init_path):
                    if component(v.imported) != component(parent):
                        found.append(v)
    return found
