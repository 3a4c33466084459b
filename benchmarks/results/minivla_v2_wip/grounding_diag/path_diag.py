# ruff: noqa  (the session's scratch experiment, kept verbatim as the record of what was run)
"""Does image content reach the last prompt token through the LLM? Predict the left board's colour there."""
import sys, time, numpy as np, torch
import grounder.vla.minivla  # noqa
from grounder.vla.minivla.modeling import MiniVLAForActionPrediction, tiny_config
from grounder.vla.teacher_forcing import load_demos
from grounder.vla.action_tokens import openvla_prompt
from transformers import AutoTokenizer
torch.set_num_threads(1); torch.manual_seed(0); rng = np.random.default_rng(0)
data, specs = load_demos("data/v2_demos,data/v2_demos_b", pattern="*_grasped.npz")
first = np.flatnonzero(data["step"] == 0)
frames = torch.from_numpy(data["frames"][first]).permute(0, 3, 1, 2).contiguous(); eps = data["episode"][first]; del data
cols = sorted({i.colour for s in specs for i in s.items if i.kind == "board"})
y = torch.tensor([cols.index(next(i for i in specs[e].items if i.kind == "board" and i.position == "left").colour) for e in eps])
perm = rng.permutation(len(eps)); test, train = perm[:400], perm[400:]
tok = AutoTokenizer.from_pretrained("benchmarks/results/minivla_v2_wip/dagger_aux")
m = MiniVLAForActionPrediction(tiny_config(vocab_size=len(tok)))
if len(sys.argv) > 2:
    which = sys.argv[2]
    for n_, mod in m.named_modules():
        if isinstance(mod, torch.nn.Linear) and (which == "all" or any(k in n_ for k in which.split(","))):
            torch.nn.init.normal_(mod.weight, std=mod.in_features ** -0.5)
    print("reinit", which)
head = torch.nn.Linear(192, len(cols)); params = list(m.parameters()) + list(head.parameters())
opt = torch.optim.AdamW(params, lr=float(sys.argv[1]))
ids = torch.tensor([tok(openvla_prompt("put the carrot on the board"))["input_ids"]])
def f(idx):
    o = m(input_ids=ids.expand(len(idx), -1), pixel_values=(frames[idx].float() / 255 - 0.5) / 0.5, output_hidden_states=True)
    return head(o.hidden_states[-1][:, -1])
t0 = time.time()
for step in range(300):
    idx = train[rng.integers(0, len(train), 64)]
    loss = torch.nn.functional.cross_entropy(f(idx), y[idx]); loss.backward(); opt.step(); opt.zero_grad()
    if (step + 1) % 50 == 0:
        with torch.no_grad(): acc = float((f(test).argmax(-1) == y[test]).float().mean())
        print(step + 1, round(loss.item(), 3), "left-colour acc", round(acc, 3), round((time.time() - t0) / 60, 1), flush=True)
