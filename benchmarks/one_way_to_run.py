"""The figures of issue 23 ("One way to run"), measured on the tree.

    python benchmarks/one_way_to_run.py

Static counts (an ``ast`` scan of the package code: ``grounder/``, ``probing/``,
``aliasing/``, ``diagnostics/``; tests and benchmark scripts are not package code):

- **CLI builders**: modules that construct or subclass ``argparse.ArgumentParser``,
  ``transformers.HfArgumentParser`` or ``trl.TrlParser``. ``grounder/args.py`` is the one
  builder; every other such module is a second one (target 1). Benchmark scripts that build
  their own ``argparse`` parser are listed apart (scripts, not entry points);
- **VLA loaders**: ``grounder.vla.base.load_vla`` (the registry loader) plus every function
  outside ``grounder/vla/base.py`` that calls a registered backend factory directly (the
  factories are read from ``_REGISTRY`` in ``base.py``; a factory's own module does not
  count) (target 1);
- **default-start copies**: literal per-family default starts: a dict literal mapping
  ``vl_think`` / ``rl4vla`` to ``pick`` / ``grasped``, or a ``"grasped" if ... else
  "pick"`` expression; ``FAMILY_DEFAULT_START`` in ``grounder/envs/tasks.py`` is the one
  (target 1);
- **camera-key copies**: the string ``"3rd_view_camera"`` (``grounder.envs.camera
  .CAMERA_NAME``) (target 1); raw ``obs["sensor_data"]`` reads outside
  ``grounder/envs/camera.py`` are listed beside it;
- **expert-frame loops**: ``grounder.envs.expert.expert_steps`` plus every function
  outside ``grounder/envs/expert.py`` that builds a ``ScriptedExpert`` and loops over its
  steps itself (target 1);
- **import cycles**: strongly connected components (size > 1) of the graph of
  module-level imports between the package modules (imports inside functions and under
  ``if TYPE_CHECKING:`` excluded) (target 0).

Documentation and repeats: README.md's line count (target <= 250) and, where the
``duplicates`` tool is on ``PATH`` (a code-review tool, not a dependency), the pairs of
places it lists outside ``tests/`` (runs of 6+ lines of the same shape; target <= 5).

Timed (subprocesses, a fresh temporary folder as the working directory, ``PYTHONPATH``
the repository): for every runnable package module (``if __name__ == "__main__"``; an
*entry point* when it has a public ``main``, a *module demo* when only a private one),
``python -m MODULE --help`` (median of 3; target < 1.5 s for ``aliasing.run``), and one
bad-input case, an unknown flag (plus what a module requires before it, e.g.
``--vla`` of the server): exit code (target 2), lines on stderr (1), seconds (< 5) and
whether anything was written into the working directory (nothing).

Writes ``benchmarks/results/one_way_to_run.csv`` (one row per figure and per entry point
and measure: ``figure, subject, value, target, met, where``) and
``benchmarks/results/one_way_to_run.png``. The machine is shared (2 CPU cores with
training jobs), so the timings are upper bounds of a quiet machine's.
"""

from __future__ import annotations

import ast
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("grounder", "probing", "aliasing", "diagnostics")
THE_BUILDER = "grounder/args.py"
PARSER_CLASSES = {"ArgumentParser", "HfArgumentParser", "TrlParser"}
FAMILIES = {"vl_think", "rl4vla"}
STARTS = {"pick", "grasped"}
CAMERA_KEY = "3rd_view_camera"
RESULTS = Path("benchmarks/results")
# What a module requires before an unknown flag can be reached.
REQUIRED = {"diagnostics.run": ["--log", "missing.jsonl"],
            "grounder.recipes.train_minivla": ["--demos", "."],
            "grounder.vla.serve": ["--vla", "minivla"]}
README_MAX_LINES = 250
DUPLICATES_MAX = 5
HELP_REPEATS = 3
TIMEOUT_S = 180


@dataclass
class Source:
    """One package module: its repository-relative path, dotted name and syntax tree."""

    path: str
    module: str
    tree: ast.Module


def package_sources(packages: tuple[str, ...] = PACKAGES) -> list[Source]:
    """Every ``.py`` file of ``packages`` (repository-relative), parsed."""
    out = []
    for pkg in packages:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            rel = f.relative_to(ROOT)
            parts = rel.with_suffix("").parts
            module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out.append(Source(rel.as_posix(), module, ast.parse(f.read_text(), str(rel))))
    return out


def benchmark_sources() -> list[Source]:
    """The benchmark scripts (``benchmarks/*.py``), parsed."""
    return [Source(f.relative_to(ROOT).as_posix(), f.stem, ast.parse(f.read_text()))
            for f in sorted((ROOT / "benchmarks").glob("*.py"))]


def _name(node: ast.AST) -> str | None:
    """``x`` of a ``Name`` or the last part of an ``Attribute`` (``argparse.X`` -> X)."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def _functions(tree: ast.AST) -> Iterator[ast.FunctionDef | ast.AsyncFunctionDef]:
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


# ---- static counts -----------------------------------------------------------------------
def parser_constructions(src: Source) -> list[str]:
    """``path:line`` of every construction (call) or subclass of a parser class."""
    hits = []
    for node in ast.walk(src.tree):
        if isinstance(node, ast.Call) and _name(node.func) in PARSER_CLASSES:
            hits.append(f"{src.path}:{node.lineno}")
        elif isinstance(node, ast.ClassDef) and any(
                _name(n) in PARSER_CLASSES for b in node.bases for n in ast.walk(b)):
            hits.append(f"{src.path}:{node.lineno}")
    return hits


def registry_factories(sources: list[Source]) -> dict[str, str]:
    """``{factory name: its module}`` of ``_REGISTRY`` in ``grounder/vla/base.py``."""
    base = next(s for s in sources if s.path == "grounder/vla/base.py")
    for node in ast.walk(base.tree):
        target = node.target if isinstance(node, ast.AnnAssign) else (
            node.targets[0] if isinstance(node, ast.Assign) else None)
        if _name(target) == "_REGISTRY" and isinstance(node.value, ast.Dict):
            out = {}
            for value in node.value.values:
                if isinstance(value, ast.Constant) and isinstance(value.value, str):
                    module, _, attr = value.value.partition(":")
                    out[attr] = module
            return out
    raise SystemExit("no _REGISTRY dict literal in grounder/vla/base.py")


def direct_backend_loads(sources: list[Source], factories: dict[str, str]) -> list[str]:
    """``path:line (function)`` of every function outside ``base.py`` calling a registered
    factory directly (not in the factory's own module)."""
    hits = []
    for src in sources:
        if src.path == "grounder/vla/base.py":
            continue
        for fn in _functions(src.tree):
            for node in ast.walk(fn):
                if isinstance(node, ast.Call) and _name(node.func) in factories \
                        and factories[_name(node.func)] != src.module:
                    hits.append(f"{src.path}:{node.lineno} ({fn.name})")
                    break
    return hits


def has_registry_loader(sources: list[Source]) -> bool:
    """Whether ``grounder/vla/base.py`` defines ``load_vla`` and it calls ``make_vla``."""
    base = next(s for s in sources if s.path == "grounder/vla/base.py")
    return any(fn.name == "load_vla" and any(
        isinstance(n, ast.Call) and _name(n.func) == "make_vla" for n in ast.walk(fn))
        for fn in _functions(base.tree))


def _const(node: ast.AST | None) -> object:
    return node.value if isinstance(node, ast.Constant) else None


def default_start_literals(sources: list[Source]) -> list[str]:
    """``path:line`` of every literal per-family default start."""
    hits = []
    for src in sources:
        for node in ast.walk(src.tree):
            if isinstance(node, ast.Dict):
                pairs = [(_const(k), _const(v)) for k, v in zip(node.keys, node.values)]
                if any(k in FAMILIES and v in STARTS for k, v in pairs):
                    hits.append(f"{src.path}:{node.lineno}")
            elif isinstance(node, ast.IfExp) and {_const(node.body), _const(node.orelse)} == STARTS:
                hits.append(f"{src.path}:{node.lineno}")
    return hits


def camera_key_literals(sources: list[Source]) -> list[str]:
    """``path:line`` of every string constant that is exactly ``"3rd_view_camera"``."""
    return [f"{src.path}:{node.lineno}" for src in sources for node in ast.walk(src.tree)
            if isinstance(node, ast.Constant) and node.value == CAMERA_KEY]


def raw_sensor_reads(sources: list[Source]) -> list[str]:
    """``path:line`` of ``obs["sensor_data"]`` subscripts outside ``grounder/envs/camera.py``."""
    return [f"{src.path}:{node.lineno}" for src in sources
            if src.path != "grounder/envs/camera.py" for node in ast.walk(src.tree)
            if isinstance(node, ast.Subscript) and _const(node.slice) == "sensor_data"]


def expert_loops(sources: list[Source]) -> list[str]:
    """``path:line (function)`` of every function outside ``grounder/envs/expert.py``
    that builds a ``ScriptedExpert`` and loops itself."""
    hits = []
    for src in sources:
        if src.path == "grounder/envs/expert.py":
            continue
        for fn in _functions(src.tree):
            builds = any(isinstance(n, ast.Call) and _name(n.func) == "ScriptedExpert"
                         for n in ast.walk(fn))
            loops = any(isinstance(n, (ast.For, ast.While)) for n in ast.walk(fn))
            if builds and loops:
                hits.append(f"{src.path}:{fn.lineno} ({fn.name})")
    return hits


def has_expert_steps(sources: list[Source]) -> bool:
    """Whether ``grounder/envs/expert.py`` defines ``expert_steps``."""
    expert = next(s for s in sources if s.path == "grounder/envs/expert.py")
    return any(fn.name == "expert_steps" for fn in _functions(expert.tree))


def _module_level_imports(src: Source) -> Iterator[tuple[str, int]]:
    """``(target, level)`` of the imports that run when the module is imported: any
    statement outside a function body, except under ``if TYPE_CHECKING:``."""

    def visit(body: list[ast.stmt]) -> Iterator[tuple[str, int]]:
        for stmt in body:
            if isinstance(stmt, ast.Import):
                yield from ((a.name, 0) for a in stmt.names)
            elif isinstance(stmt, ast.ImportFrom):
                base = stmt.module or ""
                yield from ((f"{base}.{a.name}" if base else a.name, stmt.level)
                            for a in stmt.names)
            elif isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            elif isinstance(stmt, ast.If) and "TYPE_CHECKING" in ast.unparse(stmt.test):
                yield from visit(stmt.orelse)
            else:  # class bodies, if / try / with / loops at module level
                inner = [getattr(stmt, f, []) for f in ("body", "orelse", "finalbody")]
                inner += [h.body for h in getattr(stmt, "handlers", [])]
                yield from visit([s for block in inner for s in block])
    return visit(src.tree.body)


def import_graph(sources: list[Source]) -> dict[str, set[str]]:
    """Module -> the package modules it imports at module level (relative ones resolved;
    ``from pkg import name`` is ``pkg.name`` when that is a module, else ``pkg``)."""
    modules = {s.module for s in sources}
    packages = {s.module for s in sources if s.path.endswith("__init__.py")}

    def resolve(target: str) -> str | None:
        while target and target not in modules:
            target = target.rpartition(".")[0]
        return target or None

    graph: dict[str, set[str]] = {m: set() for m in modules}
    for src in sources:
        here = src.module if src.module in packages else src.module.rpartition(".")[0]
        for target, level in _module_level_imports(src):
            if level:
                anchor = here
                for _ in range(level - 1):
                    anchor = anchor.rpartition(".")[0]
                target = f"{anchor}.{target}" if target else anchor
            dep = resolve(target)
            if dep and dep != src.module:
                graph[src.module].add(dep)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of ``graph`` (iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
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
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                out.append(sorted(component))
    return out


# ---- timed -------------------------------------------------------------------------------
def runnable_modules(sources: list[Source]) -> list[tuple[str, str]]:
    """``(module, kind)`` of every module with an ``if __name__ == "__main__"`` block:
    ``entry point`` when it defines a public ``main``, else ``module demo``."""
    out = []
    for src in sources:
        guarded = any(isinstance(n, ast.If) and "__name__" in ast.unparse(n.test)
                      and "__main__" in ast.unparse(n.test) for n in src.tree.body)
        if guarded:
            public = any(isinstance(n, ast.FunctionDef) and n.name == "main"
                         for n in src.tree.body)
            out.append((src.module, "entry point" if public else "module demo"))
    return out


def _files_under(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*")}


def run_module(module: str, args: list[str]) -> dict[str, object]:
    """``python -m module args`` in a fresh temporary working directory: exit code,
    stderr lines, seconds, and what it left there."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONDONTWRITEBYTECODE": "1"}
    with tempfile.TemporaryDirectory(prefix="one_way_to_run_") as tmp:
        cwd = Path(tmp)
        t0 = time.perf_counter()
        try:
            proc = subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=env,
                                  capture_output=True, text=True, timeout=TIMEOUT_S)
            code, err = proc.returncode, proc.stderr
        except subprocess.TimeoutExpired:
            code, err = None, "timeout"
        seconds = time.perf_counter() - t0
        written = sorted(_files_under(cwd))
    lines = [ln for ln in err.splitlines() if ln.strip()]
    return {"code": code, "stderr_lines": len(lines), "seconds": seconds,
            "written": written, "first_line": lines[0] if lines else ""}


def timed_rows(modules: list[tuple[str, str]]) -> list[dict[str, object]]:
    """Per runnable module: ``--help`` median seconds, and the unknown-flag case."""
    rows = []
    for module, kind in modules:
        helps = [run_module(module, ["--help"]) for _ in range(HELP_REPEATS)]
        help_s = statistics.median(h["seconds"] for h in helps)
        bad = run_module(module, [*REQUIRED.get(module, []), "--no-such-flag", "1"])
        where = bad["first_line"][:160]
        rows += [
            {"figure": "--help seconds (median of 3)", "subject": module, "kind": kind,
             "value": round(help_s, 2), "target": "< 1.5 (aliasing.run)",
             "met": help_s < 1.5 if module == "aliasing.run" else None,
             "where": f"exit {helps[0]['code']}"},
            {"figure": "bad input: exit code", "subject": module, "kind": kind,
             "value": bad["code"], "target": "2", "met": bad["code"] == 2, "where": where},
            {"figure": "bad input: stderr lines", "subject": module, "kind": kind,
             "value": bad["stderr_lines"], "target": "1", "met": bad["stderr_lines"] == 1,
             "where": where},
            {"figure": "bad input: seconds", "subject": module, "kind": kind,
             "value": round(bad["seconds"], 2), "target": "< 5", "met": bad["seconds"] < 5,
             "where": ""},
            {"figure": "bad input: files written", "subject": module, "kind": kind,
             "value": len(bad["written"]), "target": "0", "met": not bad["written"],
             "where": "; ".join(bad["written"][:5])},
        ]
        print(f"{module:34s} --help {help_s:5.2f} s; unknown flag: exit {bad['code']}, "
              f"{bad['stderr_lines']} line(s), {bad['seconds']:.2f} s, "
              f"{len(bad['written'])} file(s) written", flush=True)
    return rows


def static_rows(sources: list[Source], scripts: list[Source]) -> list[dict[str, object]]:
    """The counted figures, each with where its instances are."""
    builders = {h.split(":")[0]: h for s in sources for h in parser_constructions(s)}
    others = sorted(h for p, h in builders.items() if p != THE_BUILDER)
    script_parsers = sorted(h for s in scripts for h in parser_constructions(s))
    factories = registry_factories(sources)
    direct = direct_backend_loads(sources, factories)
    starts = default_start_literals(sources)
    cameras = camera_key_literals(sources)
    raw = raw_sensor_reads(sources)
    loops = expert_loops(sources)
    script_loops = expert_loops(scripts)
    cycles = [c for c in strongly_connected(import_graph(sources)) if len(c) > 1]

    def row(figure: str, value: int, target: str, met: bool, where: list[str]) -> dict:
        return {"figure": figure, "subject": "package code", "kind": "count", "value": value,
                "target": target, "met": met, "where": "; ".join(where)}

    n_builders = int(THE_BUILDER in builders) + len(others)
    n_loaders = int(has_registry_loader(sources)) + len(direct)
    n_loops = int(has_expert_steps(sources)) + len(loops)
    return [
        row("CLI builders", n_builders, "1", n_builders == 1, [THE_BUILDER, *others]),
        {**row("benchmark scripts' own argparse parsers", len(script_parsers), "-", None,
               script_parsers), "subject": "benchmarks/*.py"},
        row("VLA loaders", n_loaders, "1", n_loaders == 1,
            ["grounder/vla/base.py (load_vla)", *direct]),
        row("default-start copies", len(starts), "1", len(starts) == 1, starts),
        row("camera-key constant copies", len(cameras), "1", len(cameras) == 1, cameras),
        row("raw sensor_data reads outside grounder/envs/camera.py", len(raw), "-", None, raw),
        row("expert-frame loops", n_loops, "1", n_loops == 1,
            ["grounder/envs/expert.py (expert_steps)", *loops]),
        {**row("expert-frame loops in benchmark scripts", len(script_loops), "-", None,
               script_loops), "subject": "benchmarks/*.py"},
        row("import cycles (module level)", len(cycles), "0", not cycles,
            [" <-> ".join(c) for c in cycles]),
    ]


def readme_and_repeat_rows() -> list[dict[str, object]]:
    """README.md's length and, when the ``duplicates`` tool is installed, its pairs
    outside ``tests/`` (skipped, with a note, where it is not)."""
    import re
    import shutil

    lines = len((ROOT / "README.md").read_text().splitlines())
    # kind "lines", not "count": the figure plots counts of a few against their targets
    rows = [{"figure": "README.md lines (at most)", "subject": "README.md", "kind": "lines",
             "value": lines, "target": str(README_MAX_LINES), "met": lines <= README_MAX_LINES,
             "where": ""}]
    tool = shutil.which("duplicates")
    if tool is None:
        return rows + [{"figure": "duplicates pairs outside tests (at most)",
                        "subject": "tree", "kind": "count", "value": None, "target": "-",
                        "met": None, "where": "duplicates not on PATH"}]
    listing = subprocess.run([tool, "--most", "200", "--seconds", "120"], cwd=ROOT,
                             capture_output=True, text=True, timeout=300).stdout
    outside = [line.split(" ", 1)[1] for line in listing.splitlines()
               if re.match(r"^D\d+ ", line)
               and not all(side.startswith("tests/") for side in
                           re.findall(r"(\S+?):\d+-\d+", line))]
    return rows + [{"figure": "duplicates pairs outside tests (at most)", "subject": "tree",
                    "kind": "count", "value": len(outside), "target": str(DUPLICATES_MAX),
                    "met": len(outside) <= DUPLICATES_MAX, "where": "; ".join(outside)}]


def plot(df: pd.DataFrame, path: Path) -> None:
    """Counts against their targets, and ``--help`` seconds per runnable module."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    counts = df[(df.kind == "count") & (df.target != "-")].copy()
    counts["target_n"] = counts.target.astype(float)
    helps = df[df.figure.str.startswith("--help")].sort_values("value")
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(14, 6),
                                   gridspec_kw={"width_ratios": [1, 1.3]})
    sns.barplot(data=counts, y="figure", x="value", hue="met", dodge=False, ax=ax1,
                palette={True: "tab:green", False: "tab:red"})
    ax1.scatter(counts.target_n, range(len(counts)), marker="|", s=400, color="black",
                zorder=3, label="target")
    for container in ax1.containers:
        ax1.bar_label(container, fmt="%d", padding=3)
    ax1.set(xlabel="count in package code", ylabel="", title="Counted figures (| = target)")
    ax1.legend(title="met", loc="lower right")
    sns.barplot(data=helps, y="subject", x="value", hue="kind", dodge=False, ax=ax2)
    ax2.axvline(1.5, color="black", ls="--", lw=1)
    ax2.set(xlabel="python -m MODULE --help, median of 3 (s)", ylabel="",
            title="--help wall time (dashed: the 1.5 s target of aliasing.run)")
    bad = df[df.figure.str.startswith("bad input")]
    ok = bad.groupby("subject").met.all()
    entry = set(df[df.kind == "entry point"].subject)
    fig.suptitle(f"One way to run: unknown flag -> exit 2, one line, < 5 s, nothing written "
                 f"for {int(ok[ok.index.isin(entry)].sum())}/{len(entry)} entry points")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    """Measure, print, write the CSV and the figure."""
    sources = package_sources()
    rows = static_rows(sources, benchmark_sources()) + readme_and_repeat_rows()
    rows += timed_rows(runnable_modules(sources))
    df = pd.DataFrame(rows, columns=["figure", "subject", "kind", "value", "target", "met",
                                     "where"])
    out = ROOT / RESULTS
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "one_way_to_run.csv", index=False)
    plot(df, out / "one_way_to_run.png")
    with pd.option_context("display.width", 200, "display.max_colwidth", 90,
                           "display.max_rows", 500):
        print(df[df.kind == "count"].drop(columns="kind").to_string(index=False))
        print(df[df.kind == "lines"].drop(columns="kind").to_string(index=False))
        timed = df[~df.kind.isin(["count", "lines"])].pivot(index=["subject", "kind"], columns="figure",
                                             values="value")
        print(timed.to_string())
    print(f"wrote {RESULTS / 'one_way_to_run.csv'} and {RESULTS / 'one_way_to_run.png'}")


if __name__ == "__main__":
    main()
