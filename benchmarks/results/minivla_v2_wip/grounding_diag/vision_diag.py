# ruff: noqa  (the session's scratch experiment, kept verbatim as the record of what was run)
"""Can the MiniVLA vision tower (scratch) learn each slot's board colour?"""
import numpy as np, torch, time
import grounder.vla.minivla  # noqa
from grounder.vla.minivla.modeling import MiniVLAForActionPrediction, tiny_config
from grounder.vla.teacher_forcing import load_demos
torch.set_num_threads(1); torch.manual_seed(0); rng = np.random.default_rng(0)
data, specs = load_demos("data/v2_demos,data/v2_demos_b", pattern="*_grasped.npz")
first = np.flatnonzero(data["step"] == 0)
frames = torch.from_numpy(data["frames"][first]).permute(0, 3, 1, 2).contiguous(); eps = data["episode"][first]; del data
cols = sorted({i.colour for s in specs for i in s.items if i.kind == "board"}); C = len(cols); print(cols)
POS = {"left": 0, "center": 1, "right": 2}
Y = torch.full((len(eps), 3), -100)
for n, e in enumerate(eps):
    for it in specs[e].items:
        if it.kind == "board": Y[n, POS[it.position]] = cols.index(it.colour)
perm = rng.permutation(len(eps)); test, train = perm[:400], perm[400:]
m = MiniVLAForActionPrediction(tiny_config(vocab_size=1280)); vb = m.vision_backbone
head = torch.nn.Linear(64 * 128, 3 * C)
params = list(vb.parameters()) + list(head.parameters()); opt = torch.optim.AdamW(params, lr=1e-3)
def f(idx): return head(vb((frames[idx].float() / 255 - 0.5) / 0.5).flatten(1)).view(-1, 3, C)
t0 = time.time()
for step in range(400):
    idx = train[rng.integers(0, len(train), 64)]
    loss = torch.nn.functional.cross_entropy(f(idx).flatten(0, 1), Y[idx].flatten()); loss.backward(); opt.step(); opt.zero_grad()
    if (step + 1) % 50 == 0:
        with torch.no_grad(): p = f(test).argmax(-1); acc = float((p == Y[test])[Y[test] >= 0].float().mean())
        print(step + 1, round(loss.item(), 3), "test slot-colour acc", round(acc, 3), round((time.time() - t0) / 60, 1), flush=True)
