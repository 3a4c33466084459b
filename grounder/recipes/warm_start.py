"""Warm-start the embedded tiny grounder on the command-space prior (supervised).

    python -m grounder.recipes.warm_start --out runs/warm_start --export grounder/policy/embedded

The policy GRPO starts from ("prior", before GRPO) is a VLM that already writes grounded
commands the way the guided prompt asks. The real one (Qwen3.5-9B) knows from
pre-training what a stop sign looks like; a tiny model trained here does not, so it learns
it from commands sampled by :mod:`grounder.policy.prior_commands` for the suite's scenes:

0. optionally (``vision_pretrain_steps``, on the frames of step 1), pretrain the fresh
   vision tower to name each board's colour and shape at each place, so that its
   features carry the layout;
1. render the first camera frame of ``scenes`` train-split episodes per task (VL-Think
   with the carrot in the gripper, RL4VLA from the pick start — the evaluator's starts)
   on a simulator worker, cached in ``frames`` so reruns skip the simulator;
2. build the chat inputs exactly as :meth:`CommandPolicy.encode` does (guided prompt with
   the shipped derived prior rules, thinking off; the ``simple`` prompt set for
   ``simple_fraction`` of the rows), a fresh prior command per row;
3. train a fresh tiny ``Qwen2VLForConditionalGeneration`` (own byte-level BPE) on the
   completion ``<answer>{command}</answer><|im_end|>``, loss on completion tokens only.

Training runs on :class:`transformers.Trainer` (:func:`training_arguments` builds its
arguments from the config: AdamW, linear warm-up then a cosine to ``lr * min_lr_ratio``,
gradient clipping). Rows are drawn from a generator seeded by ``(seed, step)``, so a run
resumed from a checkpoint (``step_N/``, the trainer's state included) sees the same data
as an unbroken one.
Measure the result with ``python benchmarks/grounder_prior.py``.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from grounder.args import ArgsError, arg, check_out_dir, check_prior_rules, check_tasks
from grounder.envs.language import PLACE_PHRASES
from grounder.envs.phrasing import TRAIN_PHRASINGS, phrase
from grounder.envs.tasks import TASK_INFO, resolve_tasks
from grounder.policy.prior_commands import LAYOUT_ORDERS
from grounder.policy.tiny import TINY_KINDS
from grounder.policy.vlm import CommandPolicy, warm_start_config
from grounder.results import save_npz

PROG = "python -m grounder.recipes.warm_start"


@dataclass
class WarmStartConfig:
    """Arguments of ``python -m grounder.recipes.warm_start`` (defaults made the shipped
    ``grounder/policy/embedded`` weights)."""

    out: str = arg("runs/warm_start", "Run folder: step_N/ checkpoints (with optimizer state), "
                                      "final/, logs.")
    init: str = arg("", "Start from this saved model (a warm-start final/ or export; weights only, "
                        "fresh optimizer and schedule) instead of a random init; empty = random "
                        "init.")
    vision_init: str = arg("", "Replace the model's vision tower (with its merger) and image "
                               "processor by those of this saved model, keeping the language "
                               "model: e.g. a tower pretrained at another --image-side by "
                               "benchmarks/grounder_vision_features.py --save. Pass its "
                               "--image-side, --vision-dim and --vision-depth. Empty = keep "
                               "the model's own.")
    export: str = arg("", "Also write the final model here (grounder/policy/embedded ships it); "
                          "empty = no.")
    tasks: str = arg("vl_think,rl4vla", "Tasks or groups, comma-separated.")
    scenes: int = arg(300, "Train-split scenes per task (seeds first_seed ..).")
    first_seed: int = arg(0, "First episode seed.")
    frames: str = arg("data/warm_start/first_frames_train.npz", "Cache of rendered first frames; "
                                                                "only the scenes it lacks are "
                                                                "rendered.")
    camera_size: int = arg(128, "Camera side in pixels (the evaluator's).")
    simple_fraction: float = arg(0.2, "Fraction of rows with the simple prompt set (the "
                                      "no-reasoning ablation).")
    vision_pretrain_steps: int = arg(0, "Stage 0, on a random init only: train the vision tower "
                                        "first, with linear heads on its image features that name "
                                        "the colour and shape of the board at each place "
                                        "(pretrain_vision_tower()), on the VL-Think scenes "
                                        "among tasks. Its features then carry the layout that a "
                                        "frozen random tower mostly loses.")
    vision_pretrain_lr: float = arg(1e-3, "Learning rate of stage 0 (AdamW).")
    describe_steps: int = arg(0, "Alignment stage first (as LLaVA's): this many steps where every "
                                 "row is the image with a one-line request to describe it and the "
                                 "completion is the scene layout, so that the language model learns "
                                 "to read image tokens before the long guided prompt hides them.")
    describe_fraction: float = arg(0.0, "After the alignment stage, the fraction of rows that stay "
                                        "alignment rows (image + request -> layout), so the "
                                        "image-reading skill is rehearsed while the prior is "
                                        "learnt.")
    think_fraction: float = arg(0.0, "Fraction of rows with thinking on: the prompt asks for "
                                     "<think> and the completion reasons with the scene layout "
                                     "(prior_commands.scene_layout()) first.")
    swapped_layout_fraction: float = arg(0.0, "Fraction of thinking rows whose <think> listing "
                                              "moves the target's peers to other places than the "
                                              "image shows (swap_places()). The listing is "
                                              "teacher-forced without loss; the target line and the "
                                              "answer follow it. The target's place can then only "
                                              "be copied from the listing, not read from the image: "
                                              "this trains the copy from layout to command that "
                                              "plain rows teach too weakly (the place is one token "
                                              "among ~40).")
    phrasing_fraction: float = arg(0.0, "Fraction of command rows whose instruction is "
                                        "reworded with the train phrasing split "
                                        "(grounder.envs.phrasing: other templates and "
                                        "concept / object synonyms, disjoint from the "
                                        "evaluator's --phrasing heldout), so the grounder "
                                        "does not learn one wording per task.")
    phrasing_split: str = arg("train", "Phrasing split of the reworded rows "
                                       "(grounder.envs.phrasing.TRAIN_PHRASINGS): train (12 "
                                       "templates, the shipped grounder's) or train_wide "
                                       "(train and more: 32 templates, five noun phrases per "
                                       "task, more synonyms).")
    layout_order: str = arg("colour_shape", "Word order of the <think> listing's entries "
                                            "(prior_commands.LAYOUT_ORDERS): colour_shape "
                                            "('blue arrow middle', the shipped grounder's) or "
                                            "key_last (the attribute that singles the target "
                                            "out right before each place: 'arrow blue middle' "
                                            "among arrows, so that copying the target's place "
                                            "is a one-word match).",
                            choices=LAYOUT_ORDERS)
    prior_rules: str = arg("derived", "Prior rules of the guided prompt (as "
                                      "PolicyConfig.prior_rules).")
    # optimisation: steps, batch, the learning rate and its schedule
    steps: int = arg(3000, "Optimiser steps.")
    batch_size: int = arg(8, "Rows per step (each: one scene, one freshly sampled command).")
    lr: float = arg(1.5e-3, "Peak learning rate (AdamW; linear warm-up, cosine to lr * "
                            "min_lr_ratio).")
    min_lr_ratio: float = arg(0.1, "Final learning rate as a fraction of lr.")
    warmup: int = arg(100, "Warm-up steps.")
    vision_lr_ratio: float = arg(1.0, "Learning rate of the vision tower (and its mergers) as a "
                                      "fraction of lr.")
    # regularisers
    weight_decay: float = arg(0.01, "AdamW weight decay.")
    grad_clip: float = arg(1.0, "Gradient-norm clip.")
    feature_scale: float = arg(4.0, "Bound on the image features' mean norm, as a multiple of the "
                                    "mean norm of the text embeddings; above it a squared penalty "
                                    "applies (feature_scale_penalty()).")
    feature_penalty: float = arg(0.0, "Weight of that penalty (0 = off).")
    shift: int = arg(3, "Random-shift augmentation of the frame in pixels (0 = off).")
    kind: str = arg("qwen2_vl", "Model class (grounder.policy.tiny.TINY_KINDS); qwen3_vl adds an "
                                "absolute position embedding to the vision tower.")
    hidden: int = arg(128, "Language model width.")
    layers: int = arg(4, "Language model depth.")
    vision_depth: int = arg(2, "Vision tower blocks.")
    vision_dim: int = arg(64, "Vision tower width.")
    image_side: int = arg(140, "Model image side: 140 px -> 10x10 patches -> 25 image tokens.")
    vocab_size: int = arg(2000, "BPE vocabulary cap (the corpus saturates below it).")
    save_every: int = arg(500, "Checkpoint interval (steps).")
    max_minutes: float = arg(0.0, "Stop (and save) after this many minutes of training; 0 = no "
                                  "limit.")
    resume: bool = arg(True, "Continue from the newest step_N/ checkpoint in out if there is one.")
    log_every: int = arg(25, "Log interval (steps).")
    seed: int = arg(0, "Seed of initialisation, tokenizer corpus, data and augmentation.")
    threads: int = arg(1, "torch threads (one: the machine is shared).")

    def check(self) -> None:
        """Everything checkable before any work (raises :class:`ArgsError`, one line)."""
        tasks = check_tasks(self.tasks)
        if self.steps < 1 or self.batch_size < 1 or self.scenes < 1:
            raise ArgsError("--steps, --batch-size and --scenes must be >= 1")
        if self.first_seed < 0:
            raise ArgsError("--first-seed must be >= 0")
        for flag, value in (("--simple-fraction", self.simple_fraction),
                            ("--think-fraction", self.think_fraction),
                            ("--describe-fraction", self.describe_fraction),
                            ("--swapped-layout-fraction", self.swapped_layout_fraction),
                            ("--phrasing-fraction", self.phrasing_fraction)):
            if not 0.0 <= value <= 1.0:
                raise ArgsError(f"{flag} must be in [0, 1], got {value}")
        if self.phrasing_split not in TRAIN_PHRASINGS:
            raise ArgsError(f"--phrasing-split must be one of {', '.join(TRAIN_PHRASINGS)}, "
                            f"got {self.phrasing_split!r}")
        if self.kind not in TINY_KINDS:
            raise ArgsError(f"--kind must be one of {', '.join(TINY_KINDS)}, got {self.kind!r}")
        if self.vision_pretrain_steps < 0 or self.vision_pretrain_lr <= 0:
            raise ArgsError("--vision-pretrain-steps must be >= 0 and --vision-pretrain-lr > 0")
        if self.vision_pretrain_steps and self.init:
            raise ArgsError("--vision-pretrain-steps trains a fresh tower: it cannot go with "
                            "--init")
        if self.vision_pretrain_steps and not any(TASK_INFO[t].family == "vl_think"
                                                  for t in tasks):
            raise ArgsError("--vision-pretrain-steps needs VL-Think tasks (their boards are "
                            "the labels)")
        if self.describe_steps < 0 or self.vision_lr_ratio < 0 or self.feature_penalty < 0:
            raise ArgsError("--describe-steps, --vision-lr-ratio and --feature-penalty must "
                            "be >= 0")
        if self.feature_scale <= 0:
            raise ArgsError(f"--feature-scale must be > 0, got {self.feature_scale}")
        if self.init and not (Path(self.init) / "config.json").is_file():
            raise ArgsError(f"--init: no saved model at {self.init} (config.json missing)")
        if self.vision_init:
            shape = saved_vision_shape(self.vision_init)
            if shape is None:
                raise ArgsError(f"--vision-init: no saved grounder at {self.vision_init} "
                                "(config.json or preprocessor_config.json missing)")
            for field, value in shape.items():
                if getattr(self, field) != value:  # the run's record must say what it is
                    flag = "--" + field.replace("_", "-")
                    raise ArgsError(f"--vision-init's tower has {flag} {value}: pass {flag} "
                                    f"{value}, not {getattr(self, field)}")
        if self.lr <= 0 or self.hidden % 4 or self.hidden < 16 or self.layers < 1:
            raise ArgsError("--lr must be > 0, --hidden a multiple of 4 (>= 16), --layers >= 1")
        if self.image_side < 56 or self.image_side % 28:
            raise ArgsError(f"--image-side must be a multiple of 28 (>= 56), got "
                            f"{self.image_side}")
        check_prior_rules(self.prior_rules)
        check_out_dir(self.out)
        if self.export:
            check_out_dir(self.export, "--export")

    @classmethod
    def from_saved(cls, path: str | Path) -> WarmStartConfig:
        """The config a saved model was trained with (its ``train_config.json``; keys that
        are not fields, such as ``step``, are dropped).

        Raises:
            FileNotFoundError: ``path`` holds no warm-start ``train_config.json``.
        """
        saved = warm_start_config(path)
        if saved is None:
            raise FileNotFoundError(f"no warm-start train_config.json in {path}")
        return cls(**{k: v for k, v in saved.items() if k in cls.__dataclass_fields__})


Config = WarmStartConfig


def saved_vision_shape(path: str | Path) -> dict[str, int] | None:
    """``{"image_side", "vision_dim", "vision_depth"}`` of the grounder saved at ``path``
    (the side its processor resizes frames to: the square root of ``max_pixels``), or None
    when ``path`` holds no saved grounder."""
    folder = Path(path)
    files = [folder / "config.json", folder / "preprocessor_config.json"]
    if not all(f.is_file() for f in files):
        return None
    vision = json.loads(files[0].read_text()).get("vision_config", {})
    processor = json.loads(files[1].read_text())
    pixels = processor.get("max_pixels") or processor.get("size", {}).get("longest_edge")
    return {"image_side": round(pixels ** 0.5) if pixels else 0,
            "vision_dim": vision.get("embed_dim", 0), "vision_depth": vision.get("depth", 0)}


def with_vision_tower(model: Any, path: str | Path) -> tuple[Any, Any]:
    """``model`` with the vision tower (and merger) of the grounder saved at ``path`` in
    place of its own, and that grounder's image processor: ``(model, image_processor)``.

    The tower may differ in width, depth or image side (Qwen2-VL's tower has no learned
    position grid); its merger must emit the language model's width.

    Raises:
        ValueError: the donor's merger emits another width than the language model reads.
    """
    from grounder.policy.vlm import load_embedded

    donor, _, image_processor = load_embedded(path)
    width = donor.config.vision_config.hidden_size
    if width != model.config.text_config.hidden_size:
        raise ValueError(f"the vision tower at {path} emits {width}-d features; the language "
                         f"model reads {model.config.text_config.hidden_size}")
    model.model.visual = donor.model.visual
    model.config.vision_config = donor.config.vision_config
    return model, image_processor


def build_fresh_model(cfg: WarmStartConfig, tokenizer: Any = None) -> tuple[Any, Any, Any]:
    """(model, tokenizer, image_processor) at random init, of ``cfg``'s shape and seed; a
    fresh byte-level BPE tokenizer unless one is given."""
    from grounder.policy.tiny import build_tiny_qwen_vl, build_tiny_tokenizer

    return build_tiny_qwen_vl(cfg.kind, cfg.seed, hidden=cfg.hidden, layers=cfg.layers,
                              vision_depth=cfg.vision_depth, vision_dim=cfg.vision_dim,
                              image_side=cfg.image_side,
                              tokenizer=tokenizer or build_tiny_tokenizer(cfg.vocab_size))


# ---- 0. vision pretraining ---------------------------------------------------------------
PLACES = tuple(PLACE_PHRASES)  # left, center, right
BOARD_ATTRIBUTES = tuple(f"{a}_{p}" for p in PLACES for a in ("colour", "shape"))


def board_labels(specs: list[Any]) -> Any:
    """Colour and shape of the board at each place (``"none"`` where there is none), one
    row per scene: a ``pandas.DataFrame`` with columns :data:`BOARD_ATTRIBUTES`."""
    import pandas as pd

    rows = []
    for s in specs:
        boards = {it.position: it for it in s.items if it.kind == "board"}
        rows.append({f"{a}_{p}": getattr(boards[p], a) if p in boards else "none"
                     for p in PLACES for a in ("colour", "shape")})
    return pd.DataFrame(rows, columns=list(BOARD_ATTRIBUTES))


def image_features(model: Any, pixel_values: Any, image_grid_thw: Any) -> Any:
    """The image features (one row per image token, all images stacked) that the language
    model receives, whatever form this transformers version returns them in."""
    import torch

    feats = model.model.get_image_features(pixel_values, image_grid_thw)
    feats = getattr(feats, "pooler_output", feats)
    return torch.cat(list(feats)) if isinstance(feats, (list, tuple)) else feats


def frame_features(model: Any, policy: CommandPolicy, frames: np.ndarray,
                   batch: int = 50) -> np.ndarray:
    """(N, tokens, d) float32: the image features the language model receives for each
    frame (:func:`image_features` of ``policy``'s encoding), ``batch`` frames at a time."""
    import torch

    out = []
    with torch.no_grad():
        for lo in range(0, len(frames), batch):
            chunk = frames[lo: lo + batch]
            enc = policy.encode(chunk, ["x"] * len(chunk))
            feats = image_features(model, enc["pixel_values"], enc["image_grid_thw"])
            n = int(enc["image_grid_thw"][0].prod()) // policy.image_processor.merge_size ** 2
            out.append(feats.float().reshape(-1, n, feats.shape[-1]).numpy())
    return np.concatenate(out)


def pretrain_vision_tower(model: Any, policy: CommandPolicy, frames: np.ndarray,
                          labels: Any, steps: int, seed: int = 0, lr: float = 1e-3,
                          batch_size: int = 32) -> Any:
    """Train ``model``'s vision tower in place so that linear heads on its image features
    (all tokens of an image, concatenated) name every column of ``labels``
    (:func:`board_labels` of the scenes of ``frames``); returns the model. The heads are
    thrown away: what is kept is a tower whose features carry the scene layout."""
    import pandas as pd
    import torch
    from tqdm import tqdm

    codes = {c: pd.Categorical(labels[c]) for c in labels.columns}
    targets = torch.tensor(np.stack([codes[c].codes for c in labels.columns], 1),
                           dtype=torch.long)
    # Encode every frame once; a batch is then a slice of patch rows (same grid per image).
    enc = policy.encode(frames, ["x"] * len(frames))
    pixels = enc["pixel_values"].reshape(len(frames), -1, enc["pixel_values"].shape[-1])
    grid = enc["image_grid_thw"][:1]
    tokens = int(grid[0].prod()) // policy.image_processor.merge_size ** 2
    width = model.config.text_config.hidden_size * tokens
    heads = torch.nn.ModuleList(torch.nn.Linear(width, len(codes[c].categories))
                                for c in labels.columns)
    visual = model.model.visual
    opt = torch.optim.AdamW(list(visual.parameters()) + list(heads.parameters()), lr=lr,
                            weight_decay=0.01)
    rng = np.random.default_rng(seed)
    visual.train()
    for _ in tqdm(range(steps), desc="vision pretraining", mininterval=5):
        idx = rng.integers(0, len(frames), batch_size)
        x = image_features(model, pixels[idx].reshape(-1, pixels.shape[-1]),
                           grid.repeat(len(idx), 1)).reshape(len(idx), -1)
        loss = sum(torch.nn.functional.cross_entropy(h(x), targets[idx, k])
                   for k, h in enumerate(heads))
        opt.zero_grad()
        loss.backward()
        opt.step()
    visual.eval()
    return model


# ---- 1. first frames ---------------------------------------------------------------------
class _NoVLA:
    """Stands in for the VLA: :meth:`RolloutEngine.first_frames` only simulates."""

    def describe(self) -> dict[str, str]:
        return {"name": "none"}


def episode_specs(tasks: tuple[str, ...], scenes: int, first_seed: int = 0,
                  split: str = "train") -> list[Any]:
    """The episodes whose first frames are trained on (or, with ``split="test"``,
    measured on), grouped by task (one env per task on the worker)."""
    from grounder.envs import sample_spec

    return [sample_spec(t, s, split, TASK_INFO[t].default_start)
            for t in tasks for s in range(first_seed, first_seed + scenes)]


def first_frames(specs: list[Any], cache: str | Path, camera_size: int = 128,
                 progress: bool = True) -> np.ndarray:
    """First camera frames (N, H, W, 3) uint8 of ``specs``, rendered on one simulator
    worker process for those not yet in the ``cache`` .npz (which is then rewritten)."""
    from tqdm import tqdm

    from grounder.rollout import RolloutConfig, RolloutEngine

    cache = Path(cache)
    have: dict[str, np.ndarray] = {}
    if cache.is_file():
        with np.load(cache) as data:
            have = dict(zip(data["episode_ids"].tolist(), data["frames"]))
    todo = [s for s in specs if s.episode_id not in have]
    if todo:
        cfg = RolloutConfig(workers=1, backend="process", camera_size=camera_size)
        with RolloutEngine(_NoVLA(), cfg) as engine, tqdm(
                total=len(todo), desc="first frames", unit="scene", disable=not progress) as bar:
            for lo in range(0, len(todo), 50):
                chunk = todo[lo: lo + 50]
                for spec, frame in zip(chunk, engine.first_frames(chunk)):
                    have[spec.episode_id] = frame
                bar.update(len(chunk))
        cache.parent.mkdir(parents=True, exist_ok=True)
        ids = sorted(have)
        save_npz(cache, {"episode_ids": np.array(ids),
                         "frames": np.stack([have[i] for i in ids])})
    return np.stack([have[s.episode_id] for s in specs])


# ---- 2. batches --------------------------------------------------------------------------
def completion_text(command: str, think: str | None = None) -> str:
    """The supervised completion: the contract's answer block, after a ``<think>`` block
    when ``think`` is given (thinking on)."""
    answer = f"<answer>{command}</answer>"
    return answer if think is None else f"<think>{think}</think>\n\n{answer}"


Completion = str | tuple[str, str]
"""A supervised completion, or ``(unsupervised prefix, supervised rest)``: the prefix is
teacher-forced without loss (the swapped-layout rows' listing)."""


def build_batch(policies: dict[Any, Any], frames: np.ndarray, instructions: list[str],
                prompt_keys: list[Any], completions: list[Completion]) -> dict[str, Any]:
    """Model inputs + labels: each row's prompt encoded by the :meth:`CommandPolicy.encode`
    (the generation path) of ``policies[prompt_keys[i]]`` (a prompt set, or a
    ``(prompt set, thinking)`` pair), then the completion and eos; right-padded, labels
    -100 outside the completion (and on a completion's unsupervised prefix)."""
    import torch

    rows, labels, types, pixels, grids = [], [], [], [], []
    for frame, instruction, key, completion in zip(frames, instructions, prompt_keys,
                                                   completions):
        policy = policies[key]
        enc = policy.encode(frame[None], [instruction])
        prompt = enc["input_ids"][0].tolist()
        prefix, rest = completion if isinstance(completion, tuple) else ("", completion)
        free = policy.tokenizer(prefix, add_special_tokens=False)["input_ids"] if prefix else []
        target = policy.tokenizer(rest, add_special_tokens=False)["input_ids"]
        target = target + [policy.tokenizer.eos_token_id]
        rows.append(prompt + free + target)
        labels.append([-100] * (len(prompt) + len(free)) + target)
        types.append(enc["mm_token_type_ids"][0].tolist() + [0] * (len(free) + len(target)))
        pixels.append(enc["pixel_values"])
        grids.append(enc["image_grid_thw"])
    pad = next(iter(policies.values())).tokenizer.pad_token_id
    width = max(len(r) for r in rows)
    ids = torch.full((len(rows), width), pad, dtype=torch.long)
    lab = torch.full((len(rows), width), -100, dtype=torch.long)
    mask = torch.zeros((len(rows), width), dtype=torch.long)
    mm = torch.zeros((len(rows), width), dtype=torch.int)
    for j, (r, lb, ty) in enumerate(zip(rows, labels, types)):
        ids[j, : len(r)] = torch.tensor(r)
        lab[j, : len(lb)] = torch.tensor(lb)
        mask[j, : len(r)] = 1
        mm[j, : len(ty)] = torch.tensor(ty, dtype=torch.int)
    return {"input_ids": ids, "attention_mask": mask, "mm_token_type_ids": mm,
            "pixel_values": torch.cat(pixels), "image_grid_thw": torch.cat(grids),
            "labels": lab}


def completion_loss(model: Any, batch: dict[str, Any]) -> tuple[Any, float]:
    """Mean cross-entropy over completion tokens, and their greedy token accuracy.

    The LM head runs on completion positions only (the prompt is ~95 % of the tokens)."""
    import torch

    labels = batch["labels"]
    inputs = {k: v for k, v in batch.items() if k != "labels"}
    hidden = model.model(**inputs).last_hidden_state
    target = labels[:, 1:]
    sel = target != -100
    logits = model.lm_head(hidden[:, :-1][sel])
    loss = torch.nn.functional.cross_entropy(logits.float(), target[sel])
    acc = float((logits.argmax(-1) == target[sel]).float().mean())
    return loss, acc


class MergerCapture:
    """Forward hooks on a Qwen-VL vision tower's patch mergers (the main one and Qwen3-VL's
    deepstack ones): their outputs are what the language model receives as image tokens."""

    def __init__(self, model: Any) -> None:
        self.outputs: list[Any] = []
        self._handles = [m.register_forward_hook(self._keep) for m in model.modules()
                         if type(m).__name__.endswith("PatchMerger")]

    def _keep(self, module: Any, args: Any, output: Any) -> None:
        self.outputs.append(output)

    def pop(self) -> list[Any]:
        """The outputs captured since the last call."""
        out, self.outputs = self.outputs, []
        return out

    def remove(self) -> None:
        """Detach the hooks."""
        for h in self._handles:
            h.remove()


def feature_scale_penalty(features: list[Any], text_embeddings: Any, scale: float) -> Any:
    """Mean over mergers of ``relu(norm / (scale * text norm) - 1) ** 2``.

    Why: trained from scratch, the image features' norm grows by three orders of magnitude
    (0.6 -> 1000 in 3500 steps) while their variation across images and positions shrinks
    to 0.2 %: the language model turns image tokens into constant attention sinks and the
    vision tower stops receiving gradient (RMSNorm divides it by the norm), so the policy
    ignores the image. Bounding the scale keeps the image in play.
    """
    import torch

    bound = scale * text_embeddings.detach().norm(dim=-1).mean()
    terms = [torch.relu(f.norm(dim=-1).mean() / bound - 1) ** 2 for f in features]
    return torch.stack(terms).mean() if terms else torch.zeros(())


DESCRIBE_REQUEST = "List the boards and objects from left to right."


class DescribePolicy(CommandPolicy):
    """Encodes the alignment stage's rows: the image and the request
    (:data:`DESCRIBE_REQUEST`) in one user message, no system prompt."""

    def messages(self, instruction: str) -> list[dict]:
        """One user message: the image, then ``instruction``."""
        return [{"role": "user", "content": [{"type": "image"},
                                             {"type": "text", "text": instruction}]}]


def swap_places(spec: Any, rng: np.random.Generator) -> Any:
    """``spec`` with its target and the target's peers (the boards or plates) moved to
    other places: a random permutation of their places that moves at least one of them
    (the spec as is when there is only one)."""
    from dataclasses import replace

    peers = [k for k, it in enumerate(spec.items) if it.kind == spec.target.kind]
    places = [spec.items[k].position for k in peers]
    if len(set(places)) < 2:
        return spec
    order = list(places)
    while order == places:
        order = [places[j] for j in rng.permutation(len(places))]
    items = list(spec.items)
    for k, place in zip(peers, order):
        items[k] = replace(items[k], position=place)
    target = next(items[k] for k in peers if spec.items[k] == spec.target)
    return replace(spec, items=tuple(items), target=target)


def sample_rows(specs: list[Any], rng: np.random.Generator, batch_size: int,
                simple_fraction: float, think_fraction: float = 0.0, describe: bool = False,
                describe_fraction: float = 0.0, swapped_layout_fraction: float = 0.0,
                layout_order: str = "colour_shape"
                ) -> tuple[np.ndarray, list[tuple[str, bool]], list[Completion], list[str]]:
    """(scene indices, (prompt set, thinking) keys, completions, dimensions) of one batch;
    with ``describe``, alignment rows only (key ``("describe", False)``, the layout as
    completion); otherwise each row is one with probability ``describe_fraction``, and a
    thinking row has a swapped layout (:func:`swap_places`; the listing an unsupervised
    prefix) with probability ``swapped_layout_fraction``. Layouts are written in
    ``layout_order`` (:func:`~grounder.policy.prior_commands.scene_layout`)."""
    from grounder.policy.prior_commands import sample_prior_command, scene_layout

    idx = rng.integers(0, len(specs), batch_size)
    keys, completions, dims = [], [], []
    for i in idx:
        spec = specs[int(i)]
        # No draw when the fraction is 0: the row stream of the shipped run stays the same.
        if describe or (describe_fraction > 0 and rng.random() < describe_fraction):
            keys.append(("describe", False))
            completions.append(scene_layout(spec, with_target=False, order=layout_order))
            dims.append("layout")
            continue
        prompt_set = "simple" if rng.random() < simple_fraction else "guided"
        # No draw when thinking is off: the row stream of the shipped run stays the same.
        thinking = think_fraction > 0 and bool(rng.random() < think_fraction)
        # No draw without swapped rows: the row stream of earlier runs stays the same.
        swapped = thinking and swapped_layout_fraction > 0 and bool(
            rng.random() < swapped_layout_fraction)
        if swapped:
            spec = swap_places(spec, rng)
        command, dim = sample_prior_command(spec, rng, prompt_set)
        keys.append((prompt_set, thinking))
        text = completion_text(command,
                               scene_layout(spec, order=layout_order) if thinking else None)
        if swapped:  # the listing (up to " target:") is given, not taught
            cut = text.index(" target: ")
            completions.append((text[:cut], text[cut:]))
        else:
            completions.append(text)
        dims.append(dim)
    return idx, keys, completions, dims


def row_requests(specs: list[Any], idx: np.ndarray, keys: Sequence[tuple[str, bool]],
                 rng: np.random.Generator, phrasing_fraction: float = 0.0,
                 phrasing_split: str = "train") -> list[str]:
    """The user text of each row (:func:`sample_rows`' ``idx`` and ``keys``): the
    alignment request, or the scene's instruction, reworded with the ``phrasing_split``
    phrasing split (:func:`grounder.envs.phrasing.phrase`) with probability
    ``phrasing_fraction``."""
    requests = [DESCRIBE_REQUEST if key[0] == "describe" else specs[int(i)].instruction
                for i, key in zip(idx, keys)]
    if phrasing_fraction <= 0:  # no draw: earlier runs' streams stay the same
        return requests
    reword = rng.random(len(idx)) < phrasing_fraction
    return [phrase(specs[int(i)], phrasing_split).instruction
            if r and key[0] != "describe" else req
            for i, key, req, r in zip(idx, keys, requests, reword)]


def shift_frames(frames: np.ndarray, rng: np.random.Generator, shift: int) -> np.ndarray:
    """Random translation by up to ``shift`` px (edge-replicated), one offset per frame."""
    if shift <= 0:
        return frames
    out = np.empty_like(frames)
    for k, f in enumerate(frames):
        padded = np.pad(f, ((shift, shift), (shift, shift), (0, 0)), mode="edge")
        dy, dx = rng.integers(0, 2 * shift + 1, 2)
        out[k] = padded[dy: dy + f.shape[0], dx: dx + f.shape[1]]
    return out


# ---- 3. training -------------------------------------------------------------------------
def latest_checkpoint(out: Path) -> Path | None:
    """The newest complete ``step_N/`` in ``out``: one the trainer finished writing (its
    ``trainer_state.json`` and ``optimizer.pt`` are there); a torn one is passed over."""
    steps = [(int(p.name.split("_")[1]), p) for p in out.glob("step_*")
             if p.name.split("_")[1].isdigit() and (p / "optimizer.pt").is_file()
             and (p / "trainer_state.json").is_file()]
    return max(steps)[1] if steps else None


def save_model(path: Path, model: Any, tokenizer: Any, image_processor: Any,
               meta: dict[str, Any]) -> Path:
    """A folder :func:`grounder.policy.vlm.load_embedded` loads."""
    path.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(path)
    tokenizer.save_pretrained(path)
    image_processor.save_pretrained(path)
    (path / "train_config.json").write_text(json.dumps(meta, indent=2))
    return path


def training_arguments(cfg: WarmStartConfig) -> Any:
    """The :class:`transformers.TrainingArguments` of ``cfg``: AdamW with linear warm-up
    and a cosine to ``lr * min_lr_ratio``, gradient clipping, a checkpoint every
    ``save_every`` steps, a log line every ``log_every`` steps, CPU, steps in order (each
    step's rows come from its own generator, see :class:`StepBatches`)."""
    from transformers import TrainingArguments

    return TrainingArguments(
        output_dir=cfg.out, max_steps=cfg.steps, per_device_train_batch_size=1,
        learning_rate=cfg.lr, weight_decay=cfg.weight_decay, adam_beta1=0.9,
        adam_beta2=0.98, warmup_steps=cfg.warmup, lr_scheduler_type="cosine_warmup_with_min_lr",
        lr_scheduler_kwargs={"min_lr_rate": cfg.min_lr_ratio}, max_grad_norm=cfg.grad_clip,
        seed=cfg.seed, save_strategy="steps", save_steps=cfg.save_every,
        logging_steps=cfg.log_every, logging_first_step=True, report_to="none",
        disable_tqdm=True, use_cpu=True, train_sampling_strategy="sequential",
        remove_unused_columns=False, dataloader_pin_memory=False, dataloader_num_workers=0)


def build_optimizer(model: Any, cfg: WarmStartConfig) -> Any:
    """AdamW over every parameter (weight decay on all of them), the vision tower's at
    ``lr * vision_lr_ratio``."""
    import torch

    visual = {id(p) for p in model.model.visual.parameters()}
    groups = [{"params": [p for p in model.parameters() if id(p) not in visual], "lr": cfg.lr},
              {"params": [p for p in model.parameters() if id(p) in visual],
               "lr": cfg.lr * cfg.vision_lr_ratio}]
    return torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay,
                             betas=(0.9, 0.98))


class StepBatches:
    """The training batches as a map-style dataset, item ``step`` the whole batch of that
    step: its rows are drawn from ``default_rng([seed, step])``, so a resumed run (which
    skips the steps done without building them) sees the same data as an unbroken one."""

    def __init__(self, cfg: WarmStartConfig, specs: list[Any], frames: np.ndarray,
                 policies: dict[Any, Any]) -> None:
        self.cfg, self.specs, self.frames, self.policies = cfg, specs, frames, policies

    def __len__(self) -> int:
        return self.cfg.steps

    def __getitem__(self, step: int) -> dict[str, Any]:
        cfg = self.cfg
        rng = np.random.default_rng([cfg.seed, step])
        idx, keys, completions, _ = sample_rows(
            self.specs, rng, cfg.batch_size, cfg.simple_fraction, cfg.think_fraction,
            step < cfg.describe_steps, cfg.describe_fraction, cfg.swapped_layout_fraction,
            cfg.layout_order)
        requests = row_requests(self.specs, idx, keys, rng, cfg.phrasing_fraction,
                                cfg.phrasing_split)
        return build_batch(self.policies, shift_frames(self.frames[idx], rng, cfg.shift),
                           requests, keys, completions)


def _one_batch(items: list[dict[str, Any]]) -> dict[str, Any]:
    return items[0]


def _trainer_class() -> type:
    from transformers import Trainer

    class WarmStartTrainer(Trainer):
        """The completion loss (:func:`completion_loss`) plus the feature-scale penalty;
        the logs add the mean completion loss, token accuracy and penalty since the last
        log."""

        def __init__(self, *args: Any, feature_scale: float, feature_penalty: float,
                     **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.feature_scale, self.feature_penalty = feature_scale, feature_penalty
            self.mergers = MergerCapture(self.model)
            self.since_log: list[tuple[float, float, float]] = []

        def compute_loss(self, model: Any, inputs: dict[str, Any], return_outputs: bool = False,
                         num_items_in_batch: Any = None) -> Any:
            model = getattr(model, "module", model)
            loss, acc = completion_loss(model, inputs)
            penalty = feature_scale_penalty(self.mergers.pop(),
                                            model.get_input_embeddings().weight,
                                            self.feature_scale)
            self.since_log.append((loss.item(), acc, penalty.item()))
            total = loss + self.feature_penalty * penalty
            return (total, None) if return_outputs else total

        def log(self, logs: dict[str, float], start_time: float | None = None) -> None:
            if "loss" in logs and self.since_log:
                loss, acc, penalty = np.mean(self.since_log, axis=0)
                logs = {**logs, "completion_loss": float(loss), "token_acc": float(acc),
                        "feature_scale_penalty": float(penalty)}
                self.since_log = []
            super().log(logs, start_time)

    return WarmStartTrainer


def _callback(cfg: WarmStartConfig, out: Path, image_processor: Any,
              meta: Any) -> Any:
    """Checkpoints as ``step_N/`` folders that load like a final model, the JSON-lines log,
    the progress bar that reaches a log file, and the time budget."""
    from transformers import TrainerCallback

    from grounder.progress import progress_bar

    class _WarmStartCallback(TrainerCallback):
        def __init__(self) -> None:
            self.t0 = time.time()
            self.bar: Any = None
            self.log = open(out / "train_log.jsonl", "a")

        def minutes(self) -> float:
            return (time.time() - self.t0) / 60

        def on_train_begin(self, args, state, control, **kwargs):
            self.bar = progress_bar(desc="warm start", unit="step", initial=state.global_step,
                                    total=cfg.steps)

        def on_step_end(self, args, state, control, **kwargs):
            self.bar.update(1)
            over = bool(cfg.max_minutes) and self.minutes() > cfg.max_minutes
            control.should_save = state.global_step % cfg.save_every == 0 or over
            if over:
                print(f"time budget reached at step {state.global_step}", flush=True)
                control.should_training_stop = True

        def on_log(self, args, state, control, logs=None, **kwargs):
            if not logs or "token_acc" not in logs:
                return
            rec = {"step": state.global_step, "loss": logs["completion_loss"],
                   "token_acc": logs["token_acc"], "lr": logs.get("learning_rate"),
                   "grad_norm": logs.get("grad_norm"),
                   "feature_scale_penalty": logs["feature_scale_penalty"],
                   "minutes": self.minutes()}
            self.log.write(json.dumps(rec) + "\n")
            self.log.flush()
            self.bar.set_postfix(loss=f"{rec['loss']:.3f}", acc=f"{rec['token_acc']:.2f}")

        def on_save(self, args, state, control, **kwargs):
            step = state.global_step
            saved, path = out / f"checkpoint-{step}", out / f"step_{step}"
            if path.exists():
                shutil.rmtree(path)
            saved.rename(path)
            image_processor.save_pretrained(path)
            (path / "train_config.json").write_text(json.dumps(meta(step), indent=2))

        def on_train_end(self, args, state, control, **kwargs):
            self.bar.close()
            self.log.close()

    return _WarmStartCallback()


def train(cfg: WarmStartConfig) -> Path:
    """Run the warm start on :class:`transformers.Trainer`; returns the ``final/`` folder.

    Resumes from the newest complete ``step_N/`` in ``out`` (model, optimizer, schedule and
    step) when ``cfg.resume``."""
    import torch
    from transformers import PrinterCallback

    from grounder.policy.vlm import PolicyConfig, load_embedded

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = resolve_tasks(cfg.tasks)
    specs = episode_specs(tasks, cfg.scenes, cfg.first_seed)
    frames = first_frames(specs, cfg.frames, cfg.camera_size)

    ckpt = latest_checkpoint(out) if cfg.resume else None
    if ckpt is not None:
        model, tokenizer, image_processor = load_embedded(ckpt)
        print(f"resuming from {ckpt} (step {ckpt.name.split('_')[1]})", flush=True)
    elif cfg.init:
        model, tokenizer, image_processor = load_embedded(cfg.init)
        print(f"initialised from {cfg.init}", flush=True)
    else:
        model, tokenizer, image_processor = build_fresh_model(cfg)
        if cfg.vision_pretrain_steps:
            boarded = [k for k, s in enumerate(specs) if TASK_INFO[s.task].family == "vl_think"]
            pretrain_vision_tower(model, CommandPolicy(model, tokenizer, image_processor),
                                  frames[boarded], board_labels([specs[k] for k in boarded]),
                                  cfg.vision_pretrain_steps, cfg.seed, cfg.vision_pretrain_lr)
    if cfg.vision_init and ckpt is None:  # a resumed checkpoint already holds the new tower
        model, image_processor = with_vision_tower(model, cfg.vision_init)
        print(f"vision tower and image processor from {cfg.vision_init}", flush=True)
    policies = {(ps, th): CommandPolicy(model, tokenizer, image_processor,
                                        config=PolicyConfig(prompt_set=ps, thinking=th,
                                                            prior_rules=cfg.prior_rules))
                for ps in ("guided", "simple") for th in (False, True)}
    policies[("describe", False)] = DescribePolicy(model, tokenizer, image_processor)
    n_params = sum(p.numel() for p in model.parameters())

    def meta(step: int) -> dict[str, Any]:
        return {**asdict(cfg), "step": step, "params": int(n_params),
                "scenes_total": len(specs), "tasks_resolved": list(tasks)}

    trainer = _trainer_class()(
        model=model, args=training_arguments(cfg),
        train_dataset=StepBatches(cfg, specs, frames, policies), data_collator=_one_batch,
        processing_class=tokenizer, optimizers=(build_optimizer(model, cfg), None),
        callbacks=[_callback(cfg, out, image_processor, meta)],
        feature_scale=cfg.feature_scale, feature_penalty=cfg.feature_penalty)
    trainer.remove_callback(PrinterCallback)  # the log is train_log.jsonl and the bar
    trainer.train(resume_from_checkpoint=str(ckpt) if ckpt is not None else None)
    trainer.mergers.remove()
    model.eval()
    final = save_model(out / "final", model, tokenizer, image_processor,
                       meta(trainer.state.global_step))
    if cfg.export:
        export = Path(cfg.export)
        export.mkdir(parents=True, exist_ok=True)
        for f in final.iterdir():  # DATA.md and other hand-written files stay
            shutil.copy2(f, export / f.name)
        print(f"exported to {export}", flush=True)
    print(f"saved {final} ({n_params / 1e6:.2f}M parameters)", flush=True)
    return final


def parse_args(argv: Sequence[str] | None = None) -> WarmStartConfig:
    """CLI built from :class:`WarmStartConfig` (one-line error, exit 2, on bad input)."""
    from grounder.args import parse_config

    return parse_config(WarmStartConfig, argv, PROG, __doc__)


def run(cfg: WarmStartConfig) -> Path:
    """Check ``cfg`` and train (see :func:`train`); returns the ``final/`` folder."""
    cfg.check()
    return train(cfg)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    run(parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
