"""Train the embedded MiniVLA by behaviour cloning on the scripted expert's demonstrations.

    python -m grounder.recipes.demos --tasks vl_think --start grasped --episodes 300 --out data/demos
    python -m grounder.recipes.demos --tasks rl4vla --start pick --episodes 300 --out data/demos
    python -m grounder.recipes.train_minivla --demos data/demos --out runs/minivla --steps 6000

Instructions are Bridge-like templates drawn afresh for every sample from the episode's
ground truth (:func:`grounder.envs.language.training_instruction`): targets are described
by colour, position and simple shape words and never by their concept name, and object
names appear only for the training split's objects — as in real robot datasets, so the
model follows grounded words and not abstract symbol names.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from grounder.args import arg

if TYPE_CHECKING:
    import torch

PROG = "python -m grounder.recipes.train_minivla"
SHIPPED_DIR = Path(__file__).resolve().parents[1] / "vla" / "minivla" / "weights"


@dataclass
class TrainMiniVLAConfig:
    """Arguments of ``grounder.recipes.train_minivla`` (defaults made the shipped weights)."""

    demos: str = arg(
        "data/demos", "Folder of demonstration shards (``grounder.recipes.demos``); several "
        "comma-separated.")
    out: str = arg("runs/minivla", "Output folder: checkpoints ``step_*/`` and ``final/``.")
    save_every: int = arg(1000, "Checkpoint interval (steps).")
    steps: int = arg(6000, "Optimiser steps.")
    batch_size: int = arg(64, "Samples per step.")
    lr: float = arg(3e-4, "Peak learning rate (AdamW, linear warm-up then cosine).")
    warmup: int = arg(200, "Warm-up steps.")
    weight_decay: float = arg(0.01, "AdamW weight decay.")
    image_size: int = arg(
        96, "Model input side (camera frames are resized). With ``init_from`` at another "
        "side the vision tower's position grid is resized to it.")
    shift: int = arg(4, "Random-shift augmentation in model pixels.")
    variants: int = arg(24, "Instruction variants drawn per episode.")
    stop_at: int = arg(
        0, "Stop (and save) after this many steps, keeping the ``--steps`` schedule; 0 = "
        "run all ``--steps``.")
    max_minutes: float = arg(0.0, "Stop (and save) after this many minutes; 0 = no limit.")
    seed: int = arg(0, "Seed of initialisation, batching, augmentation and instructions.")
    threads: int = arg(2, "torch threads.")
    bf16: bool = arg(True, "bf16 autocast on CPU (AMX/AVX512-BF16 machines train ~2x faster).")
    keep_after_release: str = arg(
        "0", "Frames kept after the expert's release starts (its last close -> open switch); "
        "0 keeps every frame. One count for every ``--demos`` folder, or one per folder, "
        "comma-separated in the same order (e.g. ``4,4,0``: a folder recorded with "
        "``--hover-steps`` keeps its hover). The later retreat frames show the hand "
        "hovering over the target with the gripper open, which at 96 px looks like the "
        "pre-release hover with the object still held, and teaches the policy to let go "
        "early.")
    early_steps: int = arg(
        0, "With ``early_repeat`` > 1: frames at episode steps below this are oversampled.")
    early_repeat: int = arg(
        1, "How many times each frame at a step below ``early_steps`` enters the sampling "
        "pool. In a ``grasped`` demonstration the expert's whole lateral move, which "
        "depends on where the object is in the image, happens in the first two steps; "
        "drawn uniformly they are 1 in 8 of the samples and the policy learns the mean "
        "move per target place instead.")
    close_hold: int = arg(
        0, "Frames kept of the expert's hold after its first close command from ``pick`` "
        "(gripper shut, hand still for three steps); 0 keeps them all. The fingers shut "
        "within a step, so the hold's later frames look like the first frame of the lift "
        "yet are labelled 'stay': drawn as they are, a closed-loop policy that has closed "
        "on the object keeps holding still until the episode ends.")
    pregrasp_repeat: int = arg(
        1, "How many times each pre-grasp frame (from a ``pick`` reset through the "
        "expert's first close command: the approach, the descent and the grasp) enters "
        "the sampling pool. After the grasp the gripper stays shut for the rest of a "
        "pick episode, so drawn uniformly the shut gripper is most frames' label and the "
        "policy closes on its way to the object.")
    demo_repeat: str = arg(
        "", "How many times each ``--demos`` folder's frames enter the sampling pool, "
        "comma-separated in the same order (e.g. ``1,1,3`` to weight a DAgger round "
        "3x); empty = once each.")
    task_repeat: str = arg(
        "", "How many times the frames of the named tasks' episodes enter the sampling "
        "pool, e.g. ``multi_plate=2``; comma-separated ``task=count`` pairs, other tasks "
        "once. In multi_plate alone the words decide where the object is carried (the "
        "other RL4VLA tasks have one plate), so its transport frames are the only ones "
        "whose label the image and robot state cannot give.")
    aux_weight: float = arg(
        0.0, "Weight of an auxiliary grounding loss: a linear head (training only, not "
        "saved) regresses the target's table position (and, from ``pick``, the source "
        "object's) from the language model's state at the last prompt position, the one "
        "that predicts the first action token. Every frame then carries the answer to "
        "'where is the thing the words name', where the actions carry it only in the "
        "few frames of the sideways move; 0 = plain behaviour cloning.")
    grounding_weight: float = arg(
        0.0, "Weight of the counterfactual grounding loss: each step also asks a batch of "
        "reset frames about a random board of the scene (an instruction drawn as for the "
        "demonstrations, with that board as the target), and a linear head (training only, "
        "not saved) classifies the board's slot (left / center / right) from the last "
        "prompt state. Each demonstration frame has one target, so the action loss can be "
        "fitted from the frame alone; these questions have three answers per frame, so "
        "only the words can tell them apart. 0 = off.")
    grounding_batch: int = arg(32, "Reset frames per step for the grounding loss.")
    grounding_sources: bool = arg(
        False, "The grounding loss also asks, from ``pick``, which slot the object to move "
        "is in (a second head), with extra questions naming each object of a scene with "
        "several as the one to move: in RL4VLA the object word decides the first move, "
        "and the board questions alone never make the policy read it.")
    grounding_tasks: str = arg(
        "", "Comma-separated tasks whose reset frames the grounding loss asks about; empty "
        "= every task. A first stage on ``color`` (plain coloured boards) is a curriculum: "
        "there the word-to-board lookup forms within ~1000 steps, on the whole suite at "
        "once it had not formed after 1500.")
    init_from: str = arg(
        "", "Continue from this checkpoint (its tokenizer and norm_stats are kept) with a "
        "fresh warm-up + cosine schedule; empty = train from scratch.")
    proprio: bool = arg(
        False, "The model reads the robot state (the shards' ``states``: hand position and "
        "finger opening) as one token after the patches, as pi0 reads it. From one frame a "
        "128 px camera tells a hand at the grasp height from one a few cm above it in about "
        "92 frames of 100, and an early close gives a grasp that slips; the state says it "
        "exactly. With ``init_from`` a checkpoint that reads none, a state projector is "
        "added and every other weight kept.")
    grow_layers: int = arg(
        0, "With ``init_from``: add this many language-model decoder layers after the "
        "checkpoint's, each the identity at init (zero output projections), so the grown "
        "model acts exactly as the checkpoint did and the new layers give a second skill "
        "room without overwriting the first.")
    freeze_init: bool = arg(
        False, "With ``init_from``: train only the weights this run adds (the layers of "
        "``grow_layers``, the state projector ``proprio`` adds to a checkpoint that reads "
        "no state) and keep every weight of the checkpoint fixed, as block expansion "
        "trains only its new blocks, so the checkpoint's skills cannot be overwritten, "
        "only added to.")
    state_dropout: float = arg(
        0.25, "With ``proprio``: the fraction of samples trained with the missing-state "
        "token instead, so callers that pass no state (the analyses compare commands on "
        "images) still get an image-and-language policy.")
    init_scale: str = arg(
        "hf", "From scratch: ``hf`` draws linear weights from N(0, 0.02) (transformers' "
        "default, how minivla-v1 was made); ``fan_in`` draws the projector's and the "
        "language model's from N(0, 1/fan_in), so the image reaches the last prompt state "
        "from the first steps; ``fan_in_all`` the vision tower's too.",
        choices=["hf", "fan_in", "fan_in_all"])


HOLD_MOVE = 0.05  # a label moving the hand less than this (5 mm) holds it still


def episode_indices(episode: np.ndarray) -> list[np.ndarray]:
    """Each episode's frame indices (ascending), in the order of the episode ids: one
    sort, where a mask per episode would cost episodes x frames."""
    order = np.argsort(episode, kind="stable")
    counts = np.unique(episode, return_counts=True)[1]
    return np.split(order, np.cumsum(counts)[:-1])


def training_frames(actions: np.ndarray, episode: np.ndarray,
                    keep_after_release: int, close_hold: int = 0) -> np.ndarray:
    """Indices of the frames to train on: every frame, or with ``keep_after_release`` > 0
    only those before the episode's last close -> open gripper switch plus that many; with
    ``close_hold`` > 0, of the expert's hold after its first close command (gripper shut,
    hand still) only the first ``close_hold`` frames."""
    keep = np.ones(len(actions), bool)
    for idx in episode_indices(episode):
        is_open = actions[idx, 6] > 0
        opens = np.flatnonzero(is_open[1:] & ~is_open[:-1]) + 1
        if keep_after_release > 0 and len(opens):
            keep[idx[opens[-1] + keep_after_release:]] = False
        shuts = np.flatnonzero(~is_open[1:] & is_open[:-1]) + 1
        if close_hold > 0 and len(shuts):
            still = np.abs(actions[idx, :3]).max(1) < HOLD_MOVE
            end = shuts[0]
            while end < len(idx) and still[end] and not is_open[end]:
                end += 1
            keep[idx[shuts[0] + close_hold: end]] = False
    return np.flatnonzero(keep)


def pregrasp_frames(actions: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """Indices of each episode's frames up to and including its first close command
    (label gripper <= 0) when the episode starts open; none for an episode that starts
    with the gripper shut (a ``grasped`` start) or never closes."""
    picked = []
    for idx in episode_indices(episode):
        shut = np.flatnonzero(actions[idx, 6] <= 0)
        if len(shut) and shut[0] > 0:
            picked.append(idx[: shut[0] + 1])
    return np.concatenate(picked) if picked else np.zeros(0, np.int64)


def task_repeats(text: str) -> dict[str, int]:
    """``"multi_plate=2"`` -> ``{"multi_plate": 2}`` (``--task-repeat``; raises
    ValueError with a one-line reason)."""
    out: dict[str, int] = {}
    for pair in filter(None, (p.strip() for p in text.split(","))):
        task, _, count = pair.partition("=")
        if not count.isdigit() or int(count) < 1:
            raise ValueError(f"{pair!r} is not task=count with a count >= 1")
        out[task.strip()] = int(count)
    return out


def release_counts(text: str, folders: int) -> list[int]:
    """``--keep-after-release`` as one count per ``--demos`` folder (raises ValueError
    with a one-line reason)."""
    parts = [p.strip() for p in str(text).split(",")]
    if not all(p.isdigit() for p in parts) or len(parts) not in (1, folders):
        raise ValueError(f"{text!r}: one integer >= 0, or one per --demos folder ({folders})")
    return [int(p) for p in parts] * (folders if len(parts) == 1 else 1)


def sampling_pool(cfg: TrainMiniVLAConfig, data: dict[str, np.ndarray], specs) -> np.ndarray:
    """Indices of the frames each step draws from (:func:`training_frames`), each entered
    as many times as ``--demo-repeat``, ``--task-repeat``, ``--early-repeat`` and
    ``--pregrasp-repeat`` say, in that order."""
    from grounder.envs.tasks import resolve_tasks

    # each folder cut after the release by its own count (one cut per distinct count)
    counts = release_counts(cfg.keep_after_release, len(cfg.demos.split(",")))
    kept = []
    for count in sorted(set(counts)):
        frames = training_frames(data["actions"], data["episode"], count, cfg.close_hold)
        folders = [k for k, c in enumerate(counts) if c == count]
        kept.append(frames[np.isin(data["folder"][frames], folders)])
    pool = np.sort(np.concatenate(kept))
    repeats = [int(r) for r in cfg.demo_repeat.split(",")] if cfg.demo_repeat else []
    pool = np.concatenate([pool] + [pool[data["folder"][pool] == k]
                                    for k, r in enumerate(repeats) for _ in range(r - 1)])
    for name, count in task_repeats(cfg.task_repeat).items():
        named = set(resolve_tasks(name))  # a group (``vl_think``) names several
        in_task = np.array([specs[int(e)].task in named for e in data["episode"][pool]], bool)
        pool = np.concatenate([pool, *[pool[in_task]] * (count - 1)])
    early = pool[data["step"][pool] < cfg.early_steps]
    pregrasp = pool[np.isin(pool, pregrasp_frames(data["actions"], data["episode"]))]
    return np.concatenate([pool, *[early] * (cfg.early_repeat - 1),
                           *[pregrasp] * (cfg.pregrasp_repeat - 1)])


def right_pad(rows: list[list[int]], fill: int) -> torch.Tensor:
    """``rows`` as one ``long`` tensor, each padded on the right with ``fill``."""
    import torch

    out = torch.full((len(rows), max(len(r) for r in rows)), fill, dtype=torch.long)
    for j, r in enumerate(rows):
        out[j, : len(r)] = torch.tensor(r, dtype=torch.long)
    return out


SLOTS = ("left", "center", "right")


def slot_loss(logits: torch.Tensor, slots: torch.Tensor) -> tuple[torch.Tensor, float]:
    """Cross-entropy of slot logits and the accuracy, over the questions that ask (slot
    -1: not asked)."""
    import torch

    loss = torch.nn.functional.cross_entropy(logits, slots, ignore_index=-1)
    return loss, float((logits.argmax(-1) == slots)[slots >= 0].float().mean())


def counterfactual_questions(specs, rng: np.random.Generator, known: frozenset[str],
                             variants: int, sources: bool = False
                             ) -> list[list[tuple[str, int, int]]]:
    """For each episode, ``variants`` instructions per board of its scene, each naming that
    board as the target (drawn by :func:`grounder.envs.language.training_instruction`),
    with the board's slot index in :data:`SLOTS` and the source's slot:
    ``[(instruction, target_slot, source_slot), ...]``. Items off the three slots (none
    in the suite) are left out.

    ``source_slot`` is -1 (not asked) unless ``sources`` is set and the episode starts
    from ``pick`` (the source is on the table at reset, where its slot can be seen);
    then a scene with several objects also gets ``variants`` instructions per object,
    each naming that object as the one to move.
    """
    from grounder.envs.language import training_instruction

    questions = []
    for spec in specs:
        boards = [i for i in spec.items if i.kind != "object" and i.position in SLOTS]
        asks_source = sources and spec.start == "pick" and spec.source.position in SLOTS
        source_slot = SLOTS.index(spec.source.position) if asks_source else -1
        target_slot = SLOTS.index(spec.target.position) if spec.target.position in SLOTS else -1
        qs = [(training_instruction(spec.with_target(b), rng, known), SLOTS.index(b.position),
               source_slot) for b in boards for _ in range(variants)]
        objects = [i for i in spec.items if i.kind == "object" and i.position in SLOTS]
        if asks_source and len(objects) > 1:
            qs += [(training_instruction(spec.with_source(o), rng, known), target_slot,
                    SLOTS.index(o.position)) for o in objects for _ in range(variants)]
        questions.append(qs)
    return questions


def build_corpus(specs, rng: np.random.Generator, known: frozenset[str]) -> list[str]:
    """Text the tokenizer is trained on: training instructions, the benchmarks' raw
    instructions and every concept / object name (so they tokenise sensibly)."""
    from grounder.envs import TASKS, sample_spec
    from grounder.envs.icons import VOCABULARY
    from grounder.envs.language import training_instruction
    from grounder.envs.objects import OBJECTS, PLATES
    from grounder.envs.tasks import RL4VLA_TEMPLATES
    from grounder.vla.action_tokens import openvla_prompt

    corpus = [openvla_prompt(training_instruction(s, rng, known)) for s in specs for _ in range(4)]
    for task in TASKS:
        for seed in range(60):
            corpus.append(openvla_prompt(sample_spec(task, seed, "test").instruction))
    corpus += [c.name for v in VOCABULARY.values() for c in v]
    corpus += [o.name for o in OBJECTS] + [p.name for p in PLATES] + list(RL4VLA_TEMPLATES)
    return corpus


def run(cfg: TrainMiniVLAConfig) -> Path:
    """Behaviour cloning as ``cfg`` says; returns the ``final/`` checkpoint folder."""
    import torch
    from tqdm import tqdm
    from transformers import get_cosine_schedule_with_warmup

    from grounder.envs.language import training_instruction
    from grounder.envs.objects import objects_for_split
    from grounder.envs.tasks import resolve_tasks
    from grounder.vla.action_tokens import (
        ActionTokenizer,
        compute_norm_stats,
        compute_state_stats,
        normalize_actions,
        normalize_states,
        openvla_prompt,
    )
    from grounder.vla.minivla.modeling import (
        MiniVLAForActionPrediction,
        scale_init_by_fan_in,
        tiny_config,
        with_extra_layers,
        with_image_size,
        with_state_input,
    )
    from grounder.vla.minivla.tokenizer import train_tokenizer
    from grounder.vla.teacher_forcing import load_demos

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    data, specs = load_demos(cfg.demos)
    known = frozenset(o.name for o in objects_for_split("train"))
    if cfg.init_from:
        from transformers import PreTrainedTokenizerFast

        model = MiniVLAForActionPrediction.from_pretrained(cfg.init_from)
        if model.config.vision_config.image_size != cfg.image_size:
            model = with_image_size(model, cfg.image_size)
        tokenizer = PreTrainedTokenizerFast.from_pretrained(cfg.init_from)
        norm_stats = model.config.norm_stats
        model_cfg = model.config
    else:
        tokenizer = train_tokenizer(build_corpus(specs, rng, known))
        norm_stats = {"vlg_suite": compute_norm_stats(
            data["actions"], normalize_mask=np.array([True] * 6 + [False]))}
        model_cfg = tiny_config(vocab_size=len(tokenizer), image_size=cfg.image_size,
                                bos_token_id=tokenizer.bos_token_id,
                                eos_token_id=tokenizer.eos_token_id,
                                pad_token_id=tokenizer.pad_token_id, norm_stats=norm_stats)
        model = MiniVLAForActionPrediction(model_cfg)
        if cfg.init_scale != "hf":
            scale_init_by_fan_in(model, vision=cfg.init_scale == "fan_in_all")
    if cfg.grow_layers:
        model = with_extra_layers(model, cfg.grow_layers)
        model_cfg = model.config
    if cfg.proprio and not model.config.state_dim:
        model = with_state_input(model)
        model_cfg = model.config
        norm_stats = model_cfg.norm_stats
    if cfg.proprio:
        key = next(iter(norm_stats))
        if "proprio" not in norm_stats[key]:
            try:
                norm_stats[key]["proprio"] = compute_state_stats(data["states"])
            except ValueError:
                raise ValueError(f"--proprio: no shard under {cfg.demos} has robot states; "
                                 "record them with python -m grounder.recipes.demos") from None
        states_normed = torch.from_numpy(
            normalize_states(data["states"], norm_stats, key).astype(np.float32))
    tokens = ActionTokenizer(len(tokenizer)).encode(
        normalize_actions(data["actions"], norm_stats))
    n_params = sum(p.numel() for p in model.parameters())

    # Pre-resize every frame once (model resolution), kept as uint8.
    frames = torch.from_numpy(data.pop("frames")).permute(0, 3, 1, 2)  # one copy in memory
    if frames.shape[-1] == cfg.image_size:
        resized = frames  # already at model resolution: no second copy in memory
    else:
        resized = torch.cat([
            torch.nn.functional.interpolate(frames[i:i + 2048].float(), size=cfg.image_size,
                                            mode="bilinear", antialias=True,
                                            align_corners=False).round().clamp(0, 255).byte()
            for i in range(0, len(frames), 2048)
        ])
    del frames
    prompt_pool = [
        [tokenizer(openvla_prompt(training_instruction(s, rng, known)))["input_ids"]
         for _ in range(cfg.variants)] for s in specs
    ]
    mean = torch.tensor(model_cfg.image_mean).view(1, 3, 1, 1)
    std = torch.tensor(model_cfg.image_std).view(1, 3, 1, 1)
    if cfg.freeze_init:
        kept = set(MiniVLAForActionPrediction.from_pretrained(cfg.init_from).state_dict())
        for name, p in model.named_parameters():
            p.requires_grad_(name not in kept)
    params = [p for p in model.parameters() if p.requires_grad]
    if cfg.aux_weight > 0:
        # per-episode targets: target xy, source xy (masked unless the source is on the
        # table, i.e. visible where it was at reset), standardised over the episodes
        aux_y = torch.tensor([[*s.target.xy[:2], *s.source.xy[:2]] for s in specs],
                             dtype=torch.float32)
        aux_mask = torch.tensor([[1.0, 1.0] + [float(s.start == "pick")] * 2 for s in specs])
        aux_y = (aux_y - aux_y.mean(0)) / aux_y.std(0).clamp_min(1e-6)
        aux_head = torch.nn.Linear(model_cfg.text_config.hidden_size, 4)
        params += list(aux_head.parameters())
    if cfg.grounding_weight > 0:
        questions = [[(tokenizer(openvla_prompt(q))["input_ids"], slot, src) for q, slot, src in qs]
                     for qs in counterfactual_questions(specs, rng, known, cfg.variants,
                                                        sources=cfg.grounding_sources)]
        # groups (vl_think) expand as check() expands them
        asked_tasks = set(resolve_tasks(cfg.grounding_tasks)) if cfg.grounding_tasks else None
        resets = np.flatnonzero(data["step"] == 0)
        resets = resets[[len(questions[int(data["episode"][i])]) > 0 and (
            asked_tasks is None or specs[int(data["episode"][i])].task in asked_tasks)
            for i in resets]]
        if not len(resets):
            raise ValueError(f"--grounding-tasks {cfg.grounding_tasks!r}: no reset frames "
                             "of those tasks in --demos")
        grounding_head = torch.nn.Linear(model_cfg.text_config.hidden_size, len(SLOTS))
        params += list(grounding_head.parameters())
        if cfg.grounding_sources:  # made only when asked: its init draws from torch's RNG
            source_head = torch.nn.Linear(model_cfg.text_config.hidden_size, len(SLOTS))
            params += list(source_head.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = get_cosine_schedule_with_warmup(opt, cfg.warmup, cfg.steps)

    def save(tag: str) -> Path:
        path = out / tag
        model.save_pretrained(path)
        tokenizer.save_pretrained(path)
        (path / "train_config.json").write_text(json.dumps(
            {**asdict(cfg), "frames": int(len(pool)), "episodes": len(specs),
             "params": int(n_params),
             "trained_params": int(sum(p.numel() for p in model.parameters()
                                       if p.requires_grad))}, indent=2))
        return path

    pool = sampling_pool(cfg, data, specs)
    pad_id = tokenizer.pad_token_id
    t0 = time.time()
    log = open(out / "train_log.jsonl", "a")
    model.train()
    bar = tqdm(range(cfg.steps), desc="minivla bc", unit="step")
    for step in bar:
        idx = pool[rng.integers(0, len(pool), cfg.batch_size)]
        x = resized[idx].float()
        if cfg.shift:
            x = torch.nn.functional.pad(x, [cfg.shift] * 4, mode="replicate")
            ox, oy = rng.integers(0, 2 * cfg.shift + 1, 2)
            x = x[:, :, oy: oy + cfg.image_size, ox: ox + cfg.image_size]
        pixel_values = (x / 255.0 - mean) / std
        states = None
        if cfg.proprio:
            states = states_normed[idx].clone()
            states[torch.from_numpy(rng.random(len(idx)) < cfg.state_dropout)] = float("nan")
        rows, labels = [], []
        for i in idx:
            ep = int(data["episode"][i])
            prompt = prompt_pool[ep][int(rng.integers(cfg.variants))]
            act = tokens[i].tolist()
            rows.append(prompt + act)
            labels.append([-100] * len(prompt) + act)
        width = max(len(r) for r in rows)
        ids, lab = right_pad(rows, pad_id), right_pad(labels, -100)
        mask = right_pad([[1] * len(r) for r in rows], 0)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
            outp = model(input_ids=ids, attention_mask=mask, pixel_values=pixel_values,
                         labels=lab, output_hidden_states=cfg.aux_weight > 0, states=states)
        loss = outp.loss
        if cfg.aux_weight > 0:
            n_p = outp.logits.shape[1] - width
            last = torch.tensor([n_p + len(r) - tokens.shape[1] - 1 for r in rows])  # last prompt token
            state = outp.hidden_states[-1][torch.arange(len(rows)), last].float()
            eps = torch.from_numpy(data["episode"][idx].astype(np.int64))
            err = (aux_head(state) - aux_y[eps]) ** 2 * aux_mask[eps]
            aux_loss = err.sum() / aux_mask[eps].sum()
            loss = loss + cfg.aux_weight * aux_loss
        if cfg.grounding_weight > 0:
            g_idx = resets[rng.integers(0, len(resets), cfg.grounding_batch)]
            asked = [questions[int(data["episode"][i])] for i in g_idx]
            asked = [qs[int(rng.integers(len(qs)))] for qs in asked]
            g_width = max(len(q) for q, _, _ in asked)
            g_ids = right_pad([q for q, _, _ in asked], pad_id)
            g_mask = right_pad([[1] * len(q) for q, _, _ in asked], 0)
            g_pixels = (resized[g_idx].float() / 255.0 - mean) / std
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
                g_out = model(input_ids=g_ids, attention_mask=g_mask, pixel_values=g_pixels,
                              output_hidden_states=True,
                              states=states_normed[g_idx] if cfg.proprio else None)
            g_last = torch.tensor([g_out.logits.shape[1] - g_width + len(q) - 1
                                   for q, _, _ in asked])
            g_state = g_out.hidden_states[-1][torch.arange(len(asked)), g_last].float()
            g_logits = grounding_head(g_state)
            g_slots = torch.tensor([slot for _, slot, _ in asked])
            grounding_loss, grounding_acc = slot_loss(g_logits, g_slots)
            s_slots = torch.tensor([src for _, _, src in asked])
            source_acc = None
            if cfg.grounding_sources and (s_slots >= 0).any():
                source_loss, source_acc = slot_loss(source_head(g_state), s_slots)
                grounding_loss = grounding_loss + source_loss
            loss = loss + cfg.grounding_weight * grounding_loss
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        lr = sched.get_last_lr()[0]
        sched.step()
        opt.zero_grad(set_to_none=True)
        if step % 20 == 0:
            with torch.no_grad():
                n_p = outp.logits.shape[1] - width
                pred = outp.logits[:, n_p:-1].argmax(-1)
                tgt = lab[:, 1:]
                sel = tgt != -100
                acc = float((pred[sel] == tgt[sel]).float().mean())
            rec = {"step": step, "loss": outp.loss.item(), "token_acc": acc,
                   "lr": lr, "minutes": (time.time() - t0) / 60}
            if cfg.aux_weight > 0:
                rec["aux_loss"] = aux_loss.item()
            if cfg.grounding_weight > 0:
                rec["grounding_loss"] = grounding_loss.item()
                rec["grounding_acc"] = grounding_acc
                if source_acc is not None:
                    rec["source_acc"] = source_acc
            log.write(json.dumps(rec) + "\n")
            log.flush()
            bar.set_postfix(loss=f"{rec['loss']:.3f}", acc=f"{acc:.2f}")
        if (step + 1) % cfg.save_every == 0:
            save(f"step_{step + 1}")
        if cfg.stop_at and step + 1 >= cfg.stop_at:
            print(f"stopped at step {step + 1} (--stop-at)", flush=True)
            break
        if cfg.max_minutes and (time.time() - t0) / 60 > cfg.max_minutes:
            print(f"time budget reached at step {step + 1}", flush=True)
            break
    final = save("final")
    print(f"saved {final} ({n_params / 1e6:.2f}M parameters)")
    return final


Config = TrainMiniVLAConfig


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    run(parse_args(argv))
    return 0


def check(cfg: TrainMiniVLAConfig) -> None:
    """Validate before any data is read (raises :class:`grounder.args.ArgsError`)."""
    from grounder.args import ArgsError, check_out_dir, check_tasks

    check_out_dir(cfg.out)
    if cfg.init_from and not (Path(cfg.init_from) / "config.json").is_file():
        raise ArgsError(f"--init-from {cfg.init_from!r} is not a MiniVLA checkpoint "
                        "(no config.json)")
    if cfg.grow_layers < 0 or (cfg.grow_layers and not cfg.init_from):
        raise ArgsError(f"--grow-layers {cfg.grow_layers}: a count >= 0, and it grows an "
                        "--init-from checkpoint")
    if cfg.freeze_init and not (cfg.init_from and (cfg.grow_layers or (
            cfg.proprio and not json.loads((Path(cfg.init_from) / "config.json")
                                           .read_text()).get("state_dim")))):
        raise ArgsError("--freeze-init trains only what --grow-layers or --proprio adds "
                        "to the --init-from checkpoint, and this run adds nothing")
    for folder in cfg.demos.split(","):
        if not Path(folder).is_dir():
            raise ArgsError(f"--demos folder {folder!r} does not exist; run "
                            "python -m grounder.recipes.demos")
    if cfg.demo_repeat:
        repeats = cfg.demo_repeat.split(",")
        if len(repeats) != len(cfg.demos.split(",")) or not all(
                r.isdigit() and int(r) >= 1 for r in repeats):
            raise ArgsError(f"--demo-repeat {cfg.demo_repeat!r}: one integer >= 1 per "
                            f"--demos folder ({len(cfg.demos.split(','))})")
    try:
        repeated = task_repeats(cfg.task_repeat)
    except ValueError as err:
        raise ArgsError(f"--task-repeat: {err}") from None
    if repeated:
        check_tasks(",".join(repeated), "--task-repeat")
    if cfg.aux_weight < 0:
        raise ArgsError("--aux-weight must be >= 0")
    if cfg.grounding_weight < 0 or cfg.grounding_batch < 1:
        raise ArgsError("--grounding-weight must be >= 0 and --grounding-batch >= 1")
    if cfg.grounding_tasks:
        check_tasks(cfg.grounding_tasks, "--grounding-tasks")
    try:
        release_counts(cfg.keep_after_release, len(cfg.demos.split(",")))
    except ValueError as err:
        raise ArgsError(f"--keep-after-release {err}") from None
    if cfg.close_hold < 0:
        raise ArgsError("--close-hold must be >= 0")
    if cfg.early_steps < 0 or cfg.early_repeat < 1:
        raise ArgsError("--early-steps must be >= 0 and --early-repeat >= 1")
    if cfg.pregrasp_repeat < 1:
        raise ArgsError("--pregrasp-repeat must be >= 1")
    if cfg.stop_at < 0:
        raise ArgsError("--stop-at must be >= 0")
    if cfg.steps < 1 or cfg.batch_size < 1:
        raise ArgsError("--steps and --batch-size must be >= 1")
    if not 0 <= cfg.state_dropout <= 1:
        raise ArgsError(f"--state-dropout must be in [0, 1], got {cfg.state_dropout}")


def parse_args(argv: list[str] | None = None) -> TrainMiniVLAConfig:
    """CLI built from :class:`TrainMiniVLAConfig` (one line, exit 2 on bad input)."""
    from grounder.args import parse_resolved

    return parse_resolved(TrainMiniVLAConfig, argv, PROG, __doc__, check)[0]


if __name__ == "__main__":
    sys.exit(main())
