"""``python -m diagnostics.run --log runs/x/rollouts.jsonl``: what the learned policy writes.

Reads a rollout log (the GRPO trainer's ``rollouts.jsonl``; also the rollout engine's own
JSONL and the evaluator's ``episodes.csv``), tags every command with its grounding
dimensions, clusters the learned rewrites, tracks them over training steps and derives the
failure taxonomy, and writes under ``--out``:

- tables, each as ``.csv`` and ``.md``: ``dimensions`` (share of raw instructions vs
  rewrites using each dimension, success with / without it), ``clusters`` (per cluster:
  size, success with CI, dominant dimensions, typical commands), ``evolution`` (per step:
  length, dimension shares, success), ``evolution_tasks`` (success per step and task),
  ``trends`` (Spearman trend of each metric with the step), ``taxonomy`` (Table 3:
  failure type -> raw instruction -> dimension that helped -> learned rewrite) and
  ``taxonomy_lifts``; ``commands.csv`` (every candidate with its tags and cluster);
  ``report.md`` (all tables) and ``summary.json``;
- figures (seaborn): ``dimensions.png``, ``clusters.png``, ``cluster_dimensions.png``,
  ``evolution_length.png``, ``evolution_dimensions.png``, ``evolution_success.png``,
  ``taxonomy.png``.

Bad input (a missing or empty log, one without a usable record or without candidate
commands, bad options) is one line on stderr and exit code 2, and nothing is written.
Malformed lines (e.g. the truncated last line of a crashed run) are skipped, counted and
reported; ``--strict`` makes them an error instead.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from grounder.args import ArgsError, arg, check_out_dir

PROG = "python -m diagnostics.run"
TABLES = ("dimensions", "clusters", "evolution", "evolution_tasks", "trends", "taxonomy",
          "taxonomy_lifts")
FIGURES = ("dimensions", "clusters", "cluster_dimensions", "evolution_length",
           "evolution_dimensions", "evolution_success", "taxonomy")


@dataclass
class DiagnosticsConfig:
    """Arguments of ``diagnostics.run`` (each field is one ``--flag``)."""

    log: str = field(metadata={
        "help": "rollout log: the trainer's rollouts.jsonl (or an engine JSONL / evaluator "
                "episodes.csv); required"})
    out: str = arg("outputs/diagnostics", "output folder")
    embedder: str = arg("minilm", "sentence embeddings: minilm (offline all-MiniLM-L6-v2 "
                        "wheel; falls back to tfidf if it cannot load) or tfidf",
                        choices=("minilm", "tfidf"))
    clusters: str = arg("auto", "number of clusters K, or auto (best silhouette for K in "
                        "2..8)")
    seed: int = arg(0, "seed of k-means, SVD and bootstrap CIs")
    max_points: int = arg(25, "most step bins in the evolution tables and figures")
    policy: str = arg("", "evaluator logs: analyse only this policy's commands (default: "
                      "all)")
    strict: bool = arg(False, "a malformed line is an error (default: skip, count and "
                       "report it)")

    def check(self) -> None:
        """Check the options before any work (raises :class:`ArgsError`, one line)."""
        self.cluster_count()
        if self.seed < 0:
            raise ArgsError(f"--seed must be >= 0, got {self.seed}")
        if self.max_points < 2:
            raise ArgsError(f"--max-points must be >= 2, got {self.max_points}")
        check_out_dir(self.out)

    def cluster_count(self) -> int | str:
        """``--clusters`` as ``auto`` or K >= 1 (raises :class:`ArgsError`)."""
        if self.clusters == "auto":
            return "auto"
        try:
            k = int(self.clusters)
        except ValueError:
            raise ArgsError(f"--clusters must be a positive integer or auto, got "
                            f"{self.clusters!r}") from None
        if k < 1:
            raise ArgsError(f"--clusters must be >= 1, got {k}")
        return k


Config = DiagnosticsConfig


class InputError(ValueError):
    """A log that loads but cannot be analysed (one-line message)."""


@dataclass
class Diagnostics:
    """Everything one analysis produced (tables are DataFrames)."""

    loaded: Any
    candidates: Any
    tables: dict[str, Any]
    clusterer: Any
    evolution: Any
    taxonomy: Any
    notes: list[str]
    tokenizer: str
    seconds: float = 0.0

    def figures(self, seed: int = 0) -> dict[str, Any]:
        """The seaborn figures, by file stem."""
        from diagnostics import report

        t = self.tables
        rw = self.candidates[self.candidates["cluster"] >= 0]
        points = self.clusterer.projection(2)
        return {
            "dimensions": report.dimensions_figure(t["dimensions"]),
            "clusters": report.clusters_figure(points, rw["cluster"].to_numpy(),
                                               t["clusters"], self.clusterer.embedder_),
            "cluster_dimensions": report.cluster_dimensions_figure(t["clusters"]),
            "evolution_length": report.length_figure(self.evolution.long_, t["trends"],
                                                     seed=seed),
            "evolution_dimensions": report.dimension_evolution_figure(t["evolution"]),
            "evolution_success": report.task_success_figure(t["evolution_tasks"]),
            "taxonomy": report.taxonomy_figure(self.taxonomy.counts(), t["taxonomy_lifts"]),
        }

    def summary(self, cfg: DiagnosticsConfig | None = None) -> dict[str, Any]:
        """JSON-ready facts of the run."""
        c, cl = self.candidates, self.clusterer
        trends = self.tables["trends"].set_index("metric")
        return {
            "config": asdict(cfg) if cfg else None, "log": self.loaded.as_dict(),
            "candidates": int((c["role"] == "candidate").sum()),
            "rewrites": int((c["cluster"] >= 0).sum()),
            "distinct_rewrites": int(c.loc[c["cluster"] >= 0, "command"].nunique()),
            "episodes": int(c["group"].nunique()), "steps": int(c["step"].nunique()),
            "tasks": sorted(c["task"].unique().tolist()),
            "embedder": cl.embedder_, "embedder_note": cl.embedder_note_,
            "clusters": int(cl.n_clusters_), "silhouette": _num(cl.silhouette_),
            "k_scores": {str(k): v for k, v in cl.k_scores_.items()},
            "tokenizer": self.tokenizer,
            "trends": {m: trends.loc[m, "direction"] for m in trends.index},
            "notes": self.notes, "seconds": round(self.seconds, 1),
        }


def _num(v: float) -> float | None:
    return None if v != v else float(v)


def analyse(loaded, *, embedder: str = "minilm", clusters: int | str = "auto", seed: int = 0,
            max_points: int = 25, policy: str = "", model_path: str | None = None,
            progress: bool = False) -> Diagnostics:
    """Run every analysis on a :class:`~diagnostics.logs.LoadedLog`.

    Raises:
        InputError: no candidate commands (or none of ``policy``) to analyse.
    """
    import pandas as pd

    from diagnostics.cluster import RewriteClusterer, describe_clusters
    from diagnostics.dimensions import DimensionTagger, dimension_summary, tag_frame
    from diagnostics.evolution import PromptEvolution
    from diagnostics.logs import candidates
    from diagnostics.taxonomy import FailureTaxonomy

    t0 = time.perf_counter()
    notes: list[str] = []
    frame = loaded.frame
    if policy:
        pols = sorted(p for p in frame["policy"].dropna().unique())
        if policy not in pols:
            raise InputError(f"no commands of policy {policy!r} in {loaded.path}; policies: "
                             f"{', '.join(pols) or '(none: not an evaluator log)'}")
        frame = frame[(frame["role"] == "baseline") | (frame["policy"] == policy)]
    table = candidates(frame)
    if not (table["role"] == "candidate").any():
        raise InputError(f"no candidate commands in {loaded.path} (only the raw "
                         "instruction's baseline rollouts)")
    tagger = DimensionTagger().fit()
    tags = tag_frame(table, tagger=tagger)
    table = table.join(tags)
    is_rw = (table["role"] == "candidate") & table["is_rewrite"]
    if not is_rw.any():
        raise InputError(f"no learned rewrites in {loaded.path}: every candidate is the raw "
                         "instruction")
    fallbacks = int(((table["role"] == "candidate") & ~table["is_rewrite"]).sum())
    if fallbacks:
        notes.append(f"{fallbacks} candidate(s) equal to the raw instruction (contract "
                     "fallbacks) are left out of the rewrite clusters")
    # Dimensions: one raw instruction per episode vs the learned rewrites.
    raw = table[table["role"] == "baseline"].drop_duplicates("group")
    if raw.empty:  # engine logs: the instruction as it appears in each episode's spec
        raw = table.drop_duplicates("group").assign(command=lambda d: d["instruction"])
        raw = raw.drop(columns=list(tags.columns)).join(tag_frame(raw, tagger=tagger))
        raw = raw.assign(success=float("nan"))
    rw = table[is_rw]
    summary = pd.concat([
        dimension_summary(raw, raw["success"]).assign(commands="raw instructions"),
        dimension_summary(rw, rw["success"]).assign(commands="rewrites")], ignore_index=True)
    summary = summary[["commands", "dimension", "label", "share", "n", "success_with",
                       "success_without"]]
    # Clusters of the rewrites.
    clusterer = RewriteClusterer(clusters, embedder, seed=seed, model_path=model_path,
                                 progress=progress).fit(rw["command"].tolist(),
                                                        rw[list(tags.columns)])
    if clusterer.embedder_note_:
        notes.append(clusterer.embedder_note_)
    if clusters != "auto" and clusterer.n_clusters_ < int(clusters):
        notes.append(f"--clusters {clusters} reduced to {clusterer.n_clusters_} "
                     "(distinct rewrites)")
    table["cluster"] = -1
    table.loc[rw.index, "cluster"] = clusterer.labels_
    described = describe_clusters(table.loc[rw.index], clusterer.labels_,
                                  clusterer.centrality_)
    evo = PromptEvolution(max_points=max_points).fit(table)
    tax = FailureTaxonomy().fit(frame, table)
    if tax.outcomes_.empty:
        notes.append("no raw-instruction rollouts in the log: the failure taxonomy is empty")
    tables = {"dimensions": summary, "clusters": described, "evolution": evo.table_,
              "evolution_tasks": evo.tasks_, "trends": evo.trends_,
              "taxonomy": tax.table_, "taxonomy_lifts": tax.lifts_}
    return Diagnostics(loaded=loaded, candidates=table, tables=tables, clusterer=clusterer,
                       evolution=evo, taxonomy=tax, notes=notes, tokenizer=tagger.tokenizer_,
                       seconds=time.perf_counter() - t0)


COMMAND_COLUMNS = ("step", "group", "candidate", "task", "role", "is_rewrite", "cluster",
                   "command", "instruction", "success", "rollouts", "reward", "fallback")


def write_outputs(diag: Diagnostics, out: str | Path, cfg: DiagnosticsConfig | None = None,
                  figures: bool = True, seed: int = 0) -> list[Path]:
    """Write the tables, figures, report.md and summary.json; returns the paths."""
    import matplotlib.pyplot as plt

    from diagnostics import report
    from diagnostics.dimensions import DIMENSIONS, LENGTH_COLUMNS

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    md = [f"# Rewrite diagnostics of `{diag.loaded.path}`\n"]
    for note in ([diag.loaded.skipped_line()] if diag.loaded.skipped else []) + diag.notes:
        md.append(f"- {note}")
    for name in TABLES:
        df = diag.tables[name]
        df.to_csv(out / f"{name}.csv", index=False)
        text = report.to_markdown(df)
        (out / f"{name}.md").write_text(text)
        md += [f"\n## {name}\n", text]
        written += [out / f"{name}.csv", out / f"{name}.md"]
    cols = [*COMMAND_COLUMNS, *DIMENSIONS, *LENGTH_COLUMNS, "dimensions", "delexicalised"]
    diag.candidates[cols].to_csv(out / "commands.csv", index=False)
    (out / "report.md").write_text("\n".join(md) + "\n")
    written += [out / "commands.csv", out / "report.md"]
    if figures:
        for name, fig in diag.figures(seed).items():
            fig.savefig(out / f"{name}.png", dpi=110)
            plt.close(fig)
            written.append(out / f"{name}.png")
    (out / "summary.json").write_text(json.dumps(diag.summary(cfg), indent=2, default=str))
    written.append(out / "summary.json")
    return written


def run(cfg: DiagnosticsConfig, progress: bool = False) -> Diagnostics:
    """Load ``cfg.log``, analyse it and write every output under ``cfg.out``.

    Raises:
        ArgsError: bad options (one line), before any work.
        InputError: a log that cannot be read or analysed (one line); nothing written.
    """
    from diagnostics.logs import LogError, load_log

    cfg.check()
    try:
        loaded = load_log(cfg.log, strict=cfg.strict, progress=progress)
    except LogError as err:
        raise InputError(str(err)) from None
    if loaded.skipped:
        print(f"warning: {loaded.skipped_line()}", file=sys.stderr)
    import matplotlib

    matplotlib.use("Agg")
    if cfg.embedder == "minilm":
        import torch

        torch.set_num_threads(1)  # the machine is shared; MiniLM is quick on one thread
    diag = analyse(loaded, embedder=cfg.embedder, seed=cfg.seed,
                   clusters=cfg.cluster_count(), max_points=cfg.max_points,
                   policy=cfg.policy, progress=progress)
    write_outputs(diag, cfg.out, cfg, seed=cfg.seed)
    return diag


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    from grounder.args import parse_config

    cfg = parse_config(DiagnosticsConfig, argv, PROG, __doc__)
    try:
        diag = run(cfg, progress=sys.stderr.isatty())
    except InputError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    s = diag.summary(cfg)
    cl = diag.tables["clusters"]
    print(f"{s['log']['records']} rollouts, {s['candidates']} candidates "
          f"({s['distinct_rewrites']} distinct rewrites) over {s['steps']} step(s), "
          f"{s['episodes']} episode(s); skipped {diag.loaded.skipped} malformed line(s)")
    sil = "" if s["silhouette"] is None else f", silhouette {s['silhouette']:.2f}"
    print(f"{s['clusters']} clusters ({s['embedder']}{sil}):")
    for r in cl.itertuples():
        print(f"  {r.cluster}: n={r.size:<4} success {100 * r.success:5.1f}%  "
              f"{r.dominant}  e.g. {r.examples.split(' | ')[0]!r}")
    tr = diag.tables["trends"].set_index("metric")
    print(f"length over training: words {tr.loc['words', 'direction']} "
          f"({tr.loc['words', 'first']:.1f} -> {tr.loc['words', 'last']:.1f}), "
          f"success {tr.loc['success', 'direction']}")
    for note in diag.notes:
        print(f"note: {note}")
    print(f"outputs in {cfg.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
