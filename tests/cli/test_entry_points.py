"""The contract every entry point keeps (``Config`` / ``run`` / ``main`` on grounder.args):
``--help`` documents every field; bad input (an unknown flag, an unknown choice, a missing
path, a file as ``--out``) is one ``prog: error: ...`` line, exit 2, within seconds and
with nothing written. Plus what keeps the CLIs quick: ``import grounder.envs`` and
``--help`` load no simulator, and the packages import without cycles."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

ENTRY_POINTS = [
    "grounder.evaluate",
    "grounder.baselines.optimize",
    "grounder.recipes.derive_prior",
    "grounder.recipes.warm_start",
    "probing.run",
    "aliasing.run",
    "diagnostics.run",
    "grounder.envs.show",
    "grounder.train",
    "grounder.recipes.train_minivla",
    "grounder.recipes.demos",
    "grounder.vla.check",
    "grounder.envs.icon_sheets",
    "grounder.envs.phrasing_table",
]
MIGRATED = [e for e in ENTRY_POINTS if isinstance(e, str)]

# Arguments an entry point needs before the bad one can be reached (a required --log).
REQUIRED = {"diagnostics.run": ["--log", "missing.jsonl"],
            "grounder.recipes.train_minivla": ["--demos", "."]}
# grounder.train's --help shows the grounder's own options; --help-all every TRL field too.
FULL_HELP = {"grounder.train": "--help-all"}
# TRL's name for the output folder.
OUT_FLAG = {"grounder.train": "--output_dir"}
# Entry points that only print (no output flag).
NO_OUT = {"grounder.envs.phrasing_table"}


def _out_args(name: str, out: Path) -> list[str]:
    return [] if name in NO_OUT else [OUT_FLAG.get(name, "--out"), str(out)]
# One unknown choice and one missing path per entry point (the message it must name).
BAD_CHOICE = {
    "grounder.evaluate": (["--policies", "raw,nope"], "unknown policy 'nope'"),
    "grounder.baselines.optimize": (["--method", "dspy"], "invalid choice"),
    "grounder.recipes.derive_prior": (["--split", "val"], "invalid choice"),
    "grounder.recipes.warm_start": (["--kind", "qwen9_vl"], "--kind must be one of"),
    "probing.run": (["--vla", "nope"], "unknown VLA backend 'nope'"),
    "aliasing.run": (["--mode", "bogus"], "invalid choice"),
    "diagnostics.run": (["--embedder", "bert"], "invalid choice"),
    "grounder.envs.show": (["--task", "nope"], "unknown task 'nope'"),
    "grounder.train": (["--vla", "nope"], "unknown VLA backend 'nope'"),
    "grounder.recipes.train_minivla": (["--steps", "0"], "--steps and --batch-size must be >= 1"),
    "grounder.recipes.demos": (["--start", "auto"], "invalid choice"),
    "grounder.vla.check": (["--vla", "gpt"], "unknown VLA backend 'gpt'"),
    "grounder.envs.icon_sheets": (["--sizes", "3"], "--sizes must each be in 8-512"),
    "grounder.envs.phrasing_table": (["--seed", "-1"], "--seed must be >= 0"),
}
BAD_PATH = {
    "grounder.evaluate": (["--checkpoint", "/no/such/ckpt"], "/no/such/ckpt"),
    "grounder.baselines.optimize": (["--tasks", "color", "--checkpoint", "/no/such/ckpt"],
                                    "/no/such/ckpt"),
    "grounder.recipes.derive_prior": (["--checkpoint", "/no/such/ckpt"], "/no/such/ckpt"),
    "grounder.recipes.warm_start": (["--init", "/no/such/model"], "/no/such/model"),
    "probing.run": (["--checkpoint", "/no/such/ckpt"], "/no/such/ckpt"),
    "aliasing.run": (["--observations", "/no/such/obs.npz"], "/no/such/obs.npz"),
    "diagnostics.run": ([], "missing.jsonl"),
    "grounder.envs.show": None,  # no input path
    "grounder.train": (["--checkpoint", "/no/such/ckpt"], "/no/such/ckpt"),
    "grounder.recipes.train_minivla": (["--init-from", "/no/such/ckpt"], "/no/such/ckpt"),
    "grounder.recipes.demos": (["--policy", "/no/such/ckpt"], "/no/such/ckpt"),
    "grounder.vla.check": (["--observations", "/no/such/obs.npz"], "/no/such/obs.npz"),
    "grounder.envs.icon_sheets": None,  # no input path
    "grounder.envs.phrasing_table": None,
}
# The output the entry point writes (derive_prior's --out is a file, the others' a folder).
OUT_IS_FILE = {"grounder.recipes.derive_prior"}


def _config(name: str) -> type:
    module = importlib.import_module(name)
    assert hasattr(module, "Config") and callable(getattr(module, "run", None)), (
        f"{name} has no Config / run")
    assert dataclasses.is_dataclass(module.Config)
    return module.Config


def _main_exit(name: str, argv: list[str], capsys) -> tuple[int, str, str, float]:
    """``main(argv)`` in this process: (exit code, stdout, stderr, seconds)."""
    main = importlib.import_module(name).main
    t0 = time.perf_counter()
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    seconds = time.perf_counter() - t0
    captured = capsys.readouterr()
    return code, captured.out, captured.err, seconds


def _one_error_line(name: str, err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, f"more than one line on stderr:\n{err}"
    assert lines[0].startswith(f"python -m {name}: error: "), lines[0]
    return lines[0]


@pytest.mark.parametrize("name", ENTRY_POINTS)
def test_help_lists_every_config_field_with_its_help(name, capsys):
    config = _config(name)
    code, out, _, _ = _main_exit(name, [FULL_HELP.get(name, "--help")], capsys)
    assert code == 0
    for f in dataclasses.fields(config):
        assert f"--{f.name}" in out, f"--{f.name} missing from {name} --help"
        assert f.metadata.get("help"), f"{name}: field {f.name} has no help text"


@pytest.mark.parametrize("name", ENTRY_POINTS)
def test_unknown_flag_is_one_line_exit_2(name, capsys, tmp_path):
    _config(name)
    out = tmp_path / "out"
    code, _, err, _ = _main_exit(name, [*REQUIRED.get(name, []), "--no-such-flag", "1",
                                        *_out_args(name, out)], capsys)
    assert code == 2
    assert "--no-such-flag" in _one_error_line(name, err)
    assert not out.exists()


@pytest.mark.parametrize("name", MIGRATED)
@pytest.mark.parametrize("kind", ["choice", "path", "out"])
def test_bad_input_is_one_line_exit_2_quick_and_writes_nothing(name, kind, capsys, tmp_path,
                                                                monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative default outputs would land here
    importlib.import_module(name)  # the module's own import is not the check's time
    out = tmp_path / "out"
    if kind == "out" and name in NO_OUT:
        pytest.skip(f"{name} writes no files")
    if kind == "out":
        blocker = tmp_path / "a_file"
        blocker.write_text("not a folder")
        target = blocker / "rules.json" if name in OUT_IS_FILE else blocker
        argv, needle = [*REQUIRED.get(name, []), OUT_FLAG.get(name, "--out"), str(target)], "a_file"
        if name == "grounder.baselines.optimize":
            argv = ["--tasks", "color", *argv]
    else:
        case = (BAD_CHOICE if kind == "choice" else BAD_PATH)[name]
        if case is None:
            pytest.skip(f"{name} takes no input path")
        argv, needle = [*REQUIRED.get(name, []), *case[0], *_out_args(name, out)], case[1]
    before = set(tmp_path.iterdir())
    code, _, err, seconds = _main_exit(name, argv, capsys)
    assert code == 2
    assert needle in _one_error_line(name, err)
    assert set(tmp_path.iterdir()) == before, "nothing may be written on bad input"
    assert seconds < 5, f"{name}: the check took {seconds:.1f} s"


def _fresh_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


SIMULATOR = ("sapien", "trimesh", "mani_skill")


def test_import_grounder_envs_loads_no_simulator():
    proc = _fresh_python(
        "import sys, grounder.envs as e\n"
        "e.sample_spec('shape', 0, 'test', e.task_info('shape').default_start)\n"
        f"print(sorted(m for m in {SIMULATOR + ('torch',)!r} if m in sys.modules))")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


@pytest.mark.parametrize("name", MIGRATED)
def test_help_loads_no_simulator_and_no_torch(name):
    banned = SIMULATOR + ("torch",)
    proc = _fresh_python(
        "import sys\n"
        f"from {name} import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        f"print(sorted(m for m in {banned!r} if m in sys.modules))")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("argv", [["--no-such-flag", "1"], ["--episodes", "0"],
                                  ["--learning_rate", "1e-4", "--max_steps", "0"]])
def test_trainer_bad_input_is_caught_before_trl_is_imported(argv):
    # TRL's GRPOConfig import takes seconds (transformers' trainer utilities, PEFT, torch)
    proc = _fresh_python(
        "import sys\n"
        "from grounder.train import main\n"
        f"try:\n    main({argv!r})\nexcept SystemExit as e:\n    print('exit', e.code)\n"
        "print(sorted(m for m in ('trl', 'peft', 'torch') if m in sys.modules))")
    assert proc.stdout.strip().splitlines()[-2:] == ["exit 2", "[]"], proc.stdout + proc.stderr
    assert "grounder.train: error:" in proc.stderr


def test_trainer_reads_trl_option_names_without_importing_trl():
    from trl import GRPOConfig

    from grounder.train import GrounderConfig, GrounderOptions, trl_option_names

    assert trl_option_names() == {f.name for f in dataclasses.fields(GRPOConfig)}
    assert issubclass(GrounderConfig, GrounderOptions) and issubclass(GrounderConfig, GRPOConfig)
    cfg = GrounderConfig(output_dir="x")
    assert cfg.learning_rate == 5e-6 and cfg.num_generations == 8  # the paper's defaults


def _import_graph() -> dict[str, set[str]]:
    """Every import between the repository's modules, function-level ones included."""
    files = {}
    for pkg in ("grounder", "probing", "aliasing", "diagnostics"):
        for f in (ROOT / pkg).rglob("*.py"):
            rel = f.relative_to(ROOT).with_suffix("")
            files[".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)] = f

    def resolve(target: str) -> str | None:
        while target and target not in files:
            target = target.rpartition(".")[0]
        return target or None

    graph: dict[str, set[str]] = {m: set() for m in files}
    for module, path in files.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                targets = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            graph[module] |= {r for r in map(resolve, targets) if r and r != module}
    return graph


def test_the_packages_import_without_cycles():
    graph = _import_graph()
    seen: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles = []

    def visit(module: str, path: list[str]) -> None:
        seen[module] = 1
        for dep in sorted(graph[module]):
            if seen.get(dep) == 1:
                cycles.append(path[path.index(dep):] + [dep])
            elif dep not in seen:
                visit(dep, [*path, dep])
        seen[module] = 2

    for module in sorted(graph):
        if module not in seen:
            visit(module, [module])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


# ---- run(Config(...)) on tiny models --------------------------------------------------
@pytest.fixture(scope="module")
def tiny_minivla_dir(tmp_path_factory) -> Path:
    """A random-init tiny MiniVLA saved as a checkpoint folder (``--checkpoint DIR``)."""
    import torch

    from grounder.vla.minivla import build_tiny_minivla

    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("tiny_minivla")
    model, tokenizer = build_tiny_minivla(seed=0)
    model.save_pretrained(path)
    tokenizer.save_pretrained(path)
    return path


def _diagnostics_config(tmp_path: Path, ckpt: Path) -> dict:
    from diagnostics.synthetic import make_log

    return {"log": str(make_log(tmp_path / "rollouts.jsonl", steps=4)), "embedder": "tfidf"}


def _warm_start_config(tmp_path: Path, ckpt: Path) -> dict:
    import numpy as np

    from grounder.recipes.warm_start import episode_specs

    specs = episode_specs(("traffic",), 2)
    frames = np.random.default_rng(0).integers(0, 256, (2, 128, 128, 3), dtype=np.uint8)
    np.savez_compressed(tmp_path / "frames.npz", frames=frames,
                        episode_ids=np.array([s.episode_id for s in specs]))
    return {"tasks": "traffic", "scenes": 2, "frames": str(tmp_path / "frames.npz"),
            "steps": 1, "batch_size": 2, "warmup": 1, "hidden": 32, "layers": 1,
            "vision_depth": 1, "vision_dim": 16, "image_side": 56, "vocab_size": 800}


def _aliasing_config(tmp_path: Path, ckpt: Path) -> dict:
    import numpy as np

    from aliasing.measure import Observations
    from grounder.envs import sample_spec

    frames = np.random.default_rng(0).integers(0, 256, (2, 128, 128, 3), dtype=np.uint8)
    Observations(sample_spec("color", 0, "test", "grasped"), frames, [0, 5]).save(
        tmp_path / "obs.npz")
    return {"task": "color", "observations": str(tmp_path / "obs.npz"),
            "checkpoint": str(ckpt), "families": "base",
            "command": ["put the carrot on the red board"], "rollouts": 0}


def _evaluate_config(tmp_path: Path, ckpt: Path) -> dict:
    return {"tasks": "color", "policies": "raw,oracle", "seeds": "0", "episodes": 1,
            "checkpoint": str(ckpt), "workers": 1, "max_steps": 2}


def _probing_config(tmp_path: Path, ckpt: Path) -> dict:
    return {"checkpoint": str(ckpt), "episodes": 6, "folds": 2, "bootstrap": 20,
            "permutations": 5, "random_init": False}


def _derive_prior_config(tmp_path: Path, ckpt: Path) -> dict:
    return {"tasks": "color", "episodes": 1, "checkpoint": str(ckpt), "workers": "inline:1",
            "max_steps": 2, "contrast": False, "min_episodes": 1}


def _optimize_config(tmp_path: Path, ckpt: Path) -> dict:
    return {"method": "gepa", "tasks": "color", "budget_episodes": 4, "episodes": 2,
            "val_episodes": 1, "minibatch": 1, "reflection_lm": "tiny",
            "lm_max_new_tokens": 24, "checkpoint": str(ckpt), "workers": "inline:1",
            "max_steps": 2}


def _train_config(tmp_path: Path, ckpt: Path) -> dict:
    return {"tasks": "color", "episodes": 1, "checkpoint": str(ckpt), "policy_model": "tiny",
            "workers": "inline:1", "max_episode_steps": 2, "max_steps": 1, "save_steps": 10,
            "num_generations": 2, "per_device_train_batch_size": 2,
            "gradient_accumulation_steps": 1, "max_completion_length": 12,
            "report_to": "none", "logging_steps": 1}


def _show_config(tmp_path: Path, ckpt: Path) -> dict:
    return {"task": "color", "start": "grasped", "video": "gif", "camera_size": 64}


def _train_minivla_config(tmp_path: Path, ckpt: Path, make_demos) -> dict:
    demos, init, _ = make_demos(tmp_path, frames_per_episode=2, side=96)
    return {"demos": str(demos), "init_from": str(init), "image_size": 96, "steps": 2,
            "batch_size": 4, "warmup": 1, "threads": 1}


def _demos_config(tmp_path: Path, ckpt: Path) -> dict:
    return {"tasks": "color", "episodes": 1, "workers": 1, "camera_size": 64}


def _check_config(tmp_path: Path, ckpt: Path) -> dict:
    import numpy as np

    images = np.random.default_rng(0).integers(0, 256, (3, 96, 96, 3), dtype=np.uint8)
    commands = ["put the carrot on the red board", "put the carrot on the blue board",
                "put the carrot on the green board"]
    np.savez(tmp_path / "obs.npz", images=images, commands=np.array(commands))
    return {"checkpoint": str(ckpt), "observations": str(tmp_path / "obs.npz"),
            "samples": 16}


# Entry point -> the config fields of a small run (the output folder is added: out=, or
# grounder.train's output_dir=); those over ~15 s on a loaded two-core machine are marked
# slow (the simulator's, the figures').
RUNS = [
    pytest.param("diagnostics.run", _diagnostics_config, id="diagnostics.run",
                 marks=pytest.mark.slow),
    pytest.param("grounder.recipes.warm_start", _warm_start_config,
                 id="grounder.recipes.warm_start"),
    pytest.param("aliasing.run", _aliasing_config, id="aliasing.run", marks=pytest.mark.slow),
    pytest.param("grounder.evaluate", _evaluate_config, id="grounder.evaluate",
                 marks=pytest.mark.slow),
    pytest.param("probing.run", _probing_config, id="probing.run", marks=pytest.mark.slow),
    pytest.param("grounder.recipes.derive_prior", _derive_prior_config,
                 id="grounder.recipes.derive_prior", marks=pytest.mark.slow),
    pytest.param("grounder.baselines.optimize", _optimize_config,
                 id="grounder.baselines.optimize", marks=pytest.mark.slow),
    pytest.param("grounder.train", _train_config, id="grounder.train", marks=pytest.mark.slow),
    pytest.param("grounder.envs.show", _show_config, id="grounder.envs.show",
                 marks=pytest.mark.slow),
    pytest.param("grounder.recipes.train_minivla", _train_minivla_config,
                 id="grounder.recipes.train_minivla"),
    pytest.param("grounder.recipes.demos", _demos_config, id="grounder.recipes.demos",
                 marks=pytest.mark.slow),
    pytest.param("grounder.vla.check", _check_config, id="grounder.vla.check"),
]


@pytest.mark.parametrize(("name", "fields"), RUNS)
def test_run_config_works_on_tiny_models(name, fields, tmp_path, tiny_minivla_dir,
                                         tiny_demos_and_init, monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative default outputs (caches, logs) land here
    module = importlib.import_module(name)
    out = tmp_path / "out"
    # A file --out (derive_prior's) given as a folder gets its default file name inside it.
    target = f"{out}/" if name in OUT_IS_FILE else str(out)
    # the MiniVLA recipe also needs demonstration shards
    extra = ({"make_demos": tiny_demos_and_init}
             if "make_demos" in inspect.signature(fields).parameters else {})
    cfg = module.Config(**fields(tmp_path, tiny_minivla_dir, **extra),
                        **{OUT_FLAG.get(name, "--out").lstrip("-"): target})
    t0 = time.perf_counter()
    result = module.run(cfg)
    print(f"{name}: run(Config(...)) in {time.perf_counter() - t0:.1f} s")
    assert result is not None
    assert out.is_dir() and any(out.iterdir()), f"{name} wrote nothing under {out}"
