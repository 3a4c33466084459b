# ruff: noqa  (the session's scratch experiment, kept verbatim as the record of what was run)
"""Scratch: the smallest binding check. Which slot holds the board whose colour is named?
argv: tag steps lr [task=color] [prompt=word|sentence] [init=all|pl|hf] [patch=32] [relabel=1]
      [dim=colour|shape|both] [save=folder] [from=folder (a saved model + head: a curriculum stage)]
relabel=1: every frame is asked about a random board (one whose colour/shape is unique in
the scene), so the answer depends on the word, not on the frame alone (which a model can
memorise: each demo frame has one target)."""
import json, sys, time
import numpy as np, torch
from transformers import AutoTokenizer, get_cosine_schedule_with_warmup
import grounder.vla.minivla  # noqa registers
from grounder.vla.minivla.modeling import MiniVLAForActionPrediction, tiny_config
from grounder.vla.teacher_forcing import load_demos
from grounder.envs.language import truth_command
from grounder.vla.action_tokens import openvla_prompt

tag, steps, lr = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
opt_ = dict(a.split("=") for a in sys.argv[4:] if "=" in a)
TASKS = opt_.get("task", "color").split(",")
PROMPT = opt_.get("prompt", "word")
INIT = opt_.get("init", "all")
PATCH = int(opt_.get("patch", 32))
DIM = opt_.get("dim", "colour")
torch.set_num_threads(1); torch.manual_seed(0); rng = np.random.default_rng(0)
data, specs = load_demos("data/v2_demos,data/v2_demos_b", pattern="*_grasped.npz")
first = np.flatnonzero(data["step"] == 0)
RELABEL = opt_.get("relabel", "0") == "1"
DIMS = ["colour", "shape"] if DIM == "both" else [DIM]
def askable(s):  # (slot, dim, word) of every board named uniquely by one attribute
    boards = [i for i in s.items if i.kind == "board"]
    out = []
    for d in DIMS:
        vals = [getattr(b, d) for b in boards]
        out += [(b.position, d, getattr(b, d)) for b in boards if vals.count(getattr(b, d)) == 1]
    return out
if RELABEL:
    first = np.array([i for i in first if specs[data["episode"][i]].task in TASKS and askable(specs[data["episode"][i]])])
else:
    first = np.array([i for i in first if specs[data["episode"][i]].task in TASKS and truth_command(specs[data["episode"][i]], DIM)])
frames = torch.from_numpy(data["frames"][first]).permute(0, 3, 1, 2).contiguous()
eps = data["episode"][first]
del data
POS = {"left": 0, "center": 1, "right": 2}
y = torch.tensor([POS[specs[e].target.position] for e in eps])
def word(s):
    t = s.target
    return t.colour if DIM == "colour" else t.shape
prompts_all = [word(specs[e]) if PROMPT == "word" else truth_command(specs[e], DIM) for e in eps] if not RELABEL else None
def phrase(w, d):
    return w if PROMPT == "word" else (f"put the carrot on the {w} board" if d == "colour" else f"put the carrot on the {w}")
def ask(i, r):
    pos, d, w = askable(specs[eps[i]])[r.integers(len(askable(specs[eps[i]])))]
    return phrase(w, d), POS[pos]
n = len(eps); perm = rng.permutation(n); test = perm[: n // 10]; train = perm[n // 10:]
print(tag, "n", n, flush=True)
if RELABEL:  # fixed questions for the held-out frames (testdim=colour|shape: only those)
    tr = np.random.default_rng(1)
    if "testdim" in opt_:
        test = np.array([i for i in test if any(d == opt_["testdim"] for _, d, _ in askable(specs[eps[i]]))])
        def ask_test(i, r):
            opts = [(p, d, w) for p, d, w in askable(specs[eps[i]]) if d == opt_["testdim"]]
            pos, d, w = opts[r.integers(len(opts))]
            return phrase(w, d), POS[pos]
        qa = [ask_test(i, tr) for i in test]
    else:
        qa = [ask(i, tr) for i in test]
    test_prompts = {int(i): q for i, (q, _) in zip(test, qa)}; y_test = torch.tensor([a for _, a in qa])
tok = AutoTokenizer.from_pretrained("benchmarks/results/minivla_v2_wip/dagger_aux")
model = MiniVLAForActionPrediction(tiny_config(vocab_size=len(tok), patch_size=PATCH))
for n_, mod in model.named_modules():
    if isinstance(mod, torch.nn.Linear) and (INIT == "all" or (INIT == "pl" and n_.startswith(("language_model", "projector")))):
        torch.nn.init.normal_(mod.weight, std=mod.in_features ** -0.5)
head = torch.nn.Linear(model.config.text_config.hidden_size, 3)
if "from" in opt_:
    model = MiniVLAForActionPrediction.from_pretrained(opt_["from"])
    head.load_state_dict(torch.load(opt_["from"] + "/head.pt"))
params = list(model.parameters()) + list(head.parameters())
opt = torch.optim.AdamW(params, lr=lr, weight_decay=0.01)
sched = get_cosine_schedule_with_warmup(opt, 30, steps)
enc = {}
def forward(idx, prompts=None):
    x = (frames[idx].float() / 255.0 - 0.5) / 0.5
    prompts = prompts or [test_prompts[int(i)] if RELABEL else prompts_all[i] for i in idx]
    ids = [tok(openvla_prompt(p))["input_ids"] for p in prompts]
    w = max(map(len, ids))
    I = torch.zeros(len(ids), w, dtype=torch.long); M = torch.zeros_like(I)
    for j, r in enumerate(ids):
        I[j, :len(r)] = torch.tensor(r); M[j, :len(r)] = 1
    out = model(input_ids=I, attention_mask=M, pixel_values=x, output_hidden_states=True)
    n_p = out.logits.shape[1] - w
    last = torch.tensor([n_p + len(r) - 1 for r in ids])
    return head(out.hidden_states[-1][torch.arange(len(ids)), last])
def evaluate():
    model.eval()
    with torch.no_grad():
        pred = torch.cat([forward(test[k:k+128]).argmax(-1) for k in range(0, len(test), 128)])
    model.train(); return round(float((pred == (y_test if RELABEL else y[test])).float().mean()), 3)
t0 = time.time(); print(tag, "eval0", evaluate(), flush=True)
for step in range(steps):
    idx = train[rng.integers(0, len(train), 64)]
    if RELABEL:
        qa = [ask(i, rng) for i in idx]
        loss = torch.nn.functional.cross_entropy(forward(idx, [q for q, _ in qa]), torch.tensor([a for _, a in qa]))
    else:
        loss = torch.nn.functional.cross_entropy(forward(idx), y[idx])
    loss.backward(); torch.nn.utils.clip_grad_norm_(params, 1.0); opt.step(); sched.step(); opt.zero_grad()
    if (step + 1) % 50 == 0:
        print(tag, {"step": step + 1, "loss": round(loss.item(), 3), "min": round((time.time() - t0) / 60, 2), "acc": evaluate()}, flush=True)
if "save" in opt_:
    model.save_pretrained(opt_["save"]); torch.save(head.state_dict(), opt_["save"] + "/head.pt")
