# ruff: noqa  (the session's scratch experiment, kept verbatim as the record of what was run)
"""Scratch experiment: can MiniVLA learn colour/shape grounding from first frames?"""
import json, sys, time
import numpy as np, torch
from pathlib import Path
from transformers import AutoTokenizer, get_cosine_schedule_with_warmup
import grounder.vla.minivla  # noqa registers
from grounder.vla.minivla.modeling import MiniVLAForActionPrediction, tiny_config
from grounder.vla.teacher_forcing import load_demos
from grounder.envs.language import training_instruction, truth_command
from grounder.vla.action_tokens import openvla_prompt

init, lr, steps, tag = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
CURRIC = "attr" in sys.argv[5:]
MULTI = "multi" in sys.argv[5:]
torch.set_num_threads(1); torch.manual_seed(0); rng = np.random.default_rng(0)
data, specs = load_demos("data/v2_demos,data/v2_demos_b", pattern="*_grasped.npz")
first = np.flatnonzero(data["step"] == 0)
frames = torch.from_numpy(data["frames"][first]).permute(0, 3, 1, 2).contiguous()
eps = data["episode"][first]
del data
POS = {"left": 0, "center": 1, "right": 2}
y = torch.tensor([POS[specs[e].target.position] for e in eps])
n = len(eps); perm = rng.permutation(n); test = perm[: n // 10]; train = perm[n // 10:]
tok = AutoTokenizer.from_pretrained("benchmarks/results/minivla_v2_wip/dagger_aux")
if init == "scratch":
    model = MiniVLAForActionPrediction(tiny_config(vocab_size=len(tok), patch_size=32 if "p32" in sys.argv[5:] else 16))
else:
    model = MiniVLAForActionPrediction.from_pretrained(init)
if "reinit" in sys.argv[5:]:  # fan-in scaled init of the projector and the LLM's linears
    for n_, mod in model.named_modules():
        if isinstance(mod, torch.nn.Linear) and n_.startswith(("language_model", "projector")):
            torch.nn.init.normal_(mod.weight, std=mod.in_features ** -0.5)
head = torch.nn.Linear(model.config.text_config.hidden_size, 3)
VISPRE = "vispre" in sys.argv[5:]
if VISPRE:
    cols = sorted({i.colour for s in specs for i in s.items if i.kind == "board"})
    shp = sorted({i.shape for s in specs for i in s.items if i.kind == "board"})
    YC = torch.full((len(eps), 3), -100); YS = torch.full((len(eps), 3), -100)
    for n_, e in enumerate(eps):
        for it in specs[e].items:
            if it.kind == "board":
                YC[n_, POS[it.position]] = cols.index(it.colour); YS[n_, POS[it.position]] = shp.index(it.shape)
    vb = model.vision_backbone
    POOL = "pool" in sys.argv[5:]
    vhead = torch.nn.Linear(model.config.text_config.hidden_size if POOL else vb.num_patches * vb.embed_dim, 3 * (len(cols) + len(shp)))
    vopt = torch.optim.AdamW(list(vb.parameters()) + list(model.projector.parameters()) + list(vhead.parameters()), lr=1e-3)
    def vloss(idx):
        feats = vb((frames[idx].float() / 255 - 0.5) / 0.5)
        feats = model.projector(feats).mean(1) if POOL else feats.flatten(1)
        z = vhead(feats).view(len(idx), 3, -1)
        return (torch.nn.functional.cross_entropy(z[..., :len(cols)].flatten(0, 1), YC[idx].flatten())
                + torch.nn.functional.cross_entropy(z[..., len(cols):].flatten(0, 1), YS[idx].flatten(), ignore_index=-100))
    for vs in range(int(dict(a.split("=") for a in sys.argv[5:] if "=" in a).get("vsteps", 500))):
        idx = train[rng.integers(0, len(train), 64)]
        l = vloss(idx); l.backward(); vopt.step(); vopt.zero_grad()
        if (vs + 1) % 100 == 0: print("vispre", vs + 1, round(l.item(), 3), flush=True)
params = list(model.parameters()) + list(head.parameters())
opt = torch.optim.AdamW(params, lr=lr, weight_decay=0.01)
sched = get_cosine_schedule_with_warmup(opt, 30, steps)
mean = 0.5; std = 0.5

def forward(idx, prompts, multi=False):
    x = frames[idx].float() / 255.0
    pv = (x - mean) / std
    ids = [tok(openvla_prompt(p))["input_ids"] for p in prompts]
    w = max(map(len, ids))
    I = torch.zeros(len(ids), w, dtype=torch.long); M = torch.zeros_like(I)
    for j, r in enumerate(ids):
        I[j, :len(r)] = torch.tensor(r); M[j, :len(r)] = 1
    out = model(input_ids=I, attention_mask=M, pixel_values=pv, output_hidden_states=True)
    n_p = out.logits.shape[1] - w
    last = torch.tensor([n_p + len(r) - 1 for r in ids])
    if not multi:
        return head(out.hidden_states[-1][torch.arange(len(ids)), last])
    rows, cols = [], []
    for j, p in enumerate(prompts):
        full = openvla_prompt(p)
        start = full.rindex(p.split(" on ")[-1].split(" to ")[-1].split(" onto ")[-1].lower())
        offs = tok(full, return_offsets_mapping=True)["offset_mapping"]
        for k, (a, b) in enumerate(offs):
            if a >= start - 1:
                rows.append(j); cols.append(n_p + k)
    return head(out.hidden_states[-1][torch.tensor(rows), torch.tensor(cols)]), torch.tensor(rows)

def evaluate():
    model.eval(); res = {}
    with torch.no_grad():
        for dim in ["colour", "shape", "place"]:
            idx = [i for i in test if truth_command(specs[eps[i]], dim)]
            prompts = [truth_command(specs[eps[i]], dim) for i in idx]
            pred = torch.cat([forward(idx[k:k+128], prompts[k:k+128]).argmax(-1) for k in range(0, len(idx), 128)])
            res[dim] = round(float((pred == y[idx]).float().mean()), 3)
    model.train(); return res

log = open(f"runs/gexp/{tag}.jsonl", "w"); t0 = time.time()
print(tag, "n", n, "eval0", evaluate(), flush=True)
for step in range(steps):
    idx = train[rng.integers(0, len(train), 64)]
    if CURRIC:
        prompts = []
        for i in idx:
            opts = [c for c in (truth_command(specs[eps[i]], d) for d in ("colour", "shape")) if c]
            prompts.append(opts[rng.integers(len(opts))] if opts else truth_command(specs[eps[i]], "place"))
    else:
        prompts = [training_instruction(specs[eps[i]], rng) for i in idx]
    if MULTI:
        logits, rows = forward(idx, prompts, multi=True)
        loss = torch.nn.functional.cross_entropy(logits, y[idx][rows])
    else:
        loss = torch.nn.functional.cross_entropy(forward(idx, prompts), y[idx])
    loss.backward(); torch.nn.utils.clip_grad_norm_(params, 1.0); opt.step(); sched.step(); opt.zero_grad()
    if (step + 1) % 100 == 0:
        r = {"step": step + 1, "loss": loss.item(), "min": (time.time() - t0) / 60, **evaluate()}
        print(tag, r, flush=True); log.write(json.dumps(r) + "\n"); log.flush()
