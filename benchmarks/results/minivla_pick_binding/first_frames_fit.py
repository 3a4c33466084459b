"""Can MiniVLA v2 learn the first move from ``pick`` at all? (archived script)

    python benchmarks/results/minivla_pick_binding/first_frames_fit.py data/v2_e/final \
        --train-tasks pepper --steps 100 [--variants] [--shift 4]

Behaviour cloning on the first frames (episode step 0) of ``data/v2_demos``' RL4VLA pick
shards of ``--train-tasks`` alone (batch 32, AdamW lr 3e-4, no schedule), every 50 steps
the correlation between the predicted y token (expectation over the 256 action tokens,
teacher-forced) and the expert's on 150 held-out pepper first frames (episodes never
trained on). ``--variants`` draws each sample's instruction as the training recipe does;
``--shift`` is the recipe's random-shift augmentation.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from transformers import PreTrainedTokenizerFast

from grounder.envs.language import training_instruction
from grounder.envs.objects import objects_for_split
from grounder.vla.action_tokens import ActionTokenizer, normalize_actions, openvla_prompt
from grounder.vla.minivla.modeling import MiniVLAForActionPrediction
from grounder.vla.teacher_forcing import load_demos

LINKS = "data/rl4vla_pick_links/v2_demos"  # symbolic links to data/v2_demos/*_pick.*


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("checkpoint")
    parser.add_argument("--train-tasks", default="pepper")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--variants", action="store_true")
    parser.add_argument("--shift", type=int, default=0)
    a = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = MiniVLAForActionPrediction.from_pretrained(a.checkpoint)
    tok = PreTrainedTokenizerFast.from_pretrained(a.checkpoint)
    data, specs = load_demos(LINKS, "*_pick.npz")
    task = np.array([specs[e].task for e in data["episode"]])
    first = np.flatnonzero(data["step"] == 0)
    test = first[task[first] == "pepper"][-150:]
    fit = first[np.isin(task[first], a.train_tasks.split(","))
                & ~np.isin(data["episode"][first], data["episode"][test])]
    tokens = ActionTokenizer(len(tok)).encode(
        normalize_actions(data["actions"], model.config.norm_stats))
    mean = torch.tensor(model.config.image_mean).view(1, 3, 1, 1)
    std = torch.tensor(model.config.image_std).view(1, 3, 1, 1)
    known = frozenset(o.name for o in objects_for_split("train"))
    rng = np.random.default_rng(0)

    def prompt(i: int, train: bool) -> list[int]:
        spec = specs[data["episode"][i]]
        text = training_instruction(spec, rng, known) if train and a.variants else spec.instruction
        return tok(openvla_prompt(text))["input_ids"]

    def batch(rows: np.ndarray, train: bool):
        x = torch.from_numpy(data["frames"][rows]).permute(0, 3, 1, 2).float()
        if train and a.shift:
            x = torch.nn.functional.pad(x, [a.shift] * 4, mode="replicate")
            ox, oy = rng.integers(0, 2 * a.shift + 1, 2)
            x = x[:, :, oy:oy + 128, ox:ox + 128]
        prompts = [prompt(i, train) for i in rows]
        seqs = [p + tokens[i].tolist() for p, i in zip(prompts, rows)]
        width = max(map(len, seqs))
        ids = torch.full((len(seqs), width), tok.pad_token_id)
        labels = torch.full((len(seqs), width), -100)
        mask = torch.zeros((len(seqs), width), dtype=torch.long)
        for k, (p, s) in enumerate(zip(prompts, seqs)):
            ids[k, :len(s)] = torch.tensor(s)
            mask[k, :len(s)] = 1
            labels[k, len(p):len(s)] = torch.tensor(s[len(p):])
        return (x / 255 - mean) / std, ids, mask, labels, [len(p) for p in prompts]

    def held_out_r() -> float:
        model.eval()
        predicted = []
        with torch.no_grad():
            for lo in range(0, len(test), 50):
                x, ids, mask, _, lengths = batch(test[lo:lo + 50], train=False)
                logits = model(input_ids=ids, attention_mask=mask, pixel_values=x).logits
                n_patches = logits.shape[1] - ids.shape[1]
                at = torch.tensor(lengths) + n_patches  # the position that predicts y
                probs = torch.softmax(logits[torch.arange(len(at)), at][:, -256:], -1)
                predicted.append((probs * torch.arange(256).float()).sum(-1).numpy())
        model.train()
        return float(np.corrcoef(np.concatenate(predicted), tokens[test, 1])[0, 1])

    opt = torch.optim.AdamW(model.parameters(), lr=3e-4)
    t0 = time.time()
    print(f"{len(fit)} training first frames; step 0 held-out r {held_out_r():.3f}")
    for step in range(1, a.steps + 1):
        x, ids, mask, labels, _ = batch(fit[rng.integers(0, len(fit), 32)], train=True)
        loss = model(input_ids=ids, attention_mask=mask, pixel_values=x, labels=labels).loss
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        opt.zero_grad()
        if step % 50 == 0:
            print(f"step {step} loss {loss.item():.3f} held-out r {held_out_r():.3f} "
                  f"({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
