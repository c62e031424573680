"""Can a planner network fit a teacher's slot labels? Fit on cached DAgger labels, test on held-back episodes.

    PYTHONPATH=. python bench/distil_capacity.py runs/distil2/labels-g-w10-pi-s11.pkl rel mrtagent-ppo-gaussian-10
    PYTHONPATH=. python bench/distil_capacity.py runs/distil3/labels-g-next-pi-s11.pkl next mrtagent-ppo-gaussian-10

Reads a ``bc_cache`` pickle written by ``mrta train`` (planner inputs, the teacher's slots and its
soft targets over LA slots), fits planner networks by the expected-regret loss of train.py
(``bc_loss: regret``: sum_s pi(s) rho_s, rho_s = (J_s - J_min) / tau) on the first 16 episodes,
and prints every 5 epochs, on those and on the remaining episodes: agreement of the greedy slot
with the teacher's, the greedy slot's regret rho and the expected regret. Networks: the
checkpoint's planner (widened to the layout if it is a narrower one; lr 3e-4), a fresh 16-wide one and a fresh 64-wide
one (lr 1e-3), 30 epochs, minibatch 256, one thread. If the wide network fits no better than
the small one on held-back episodes, the labels are not predictable from these features
(capacity is not what limits the student; docs/training.md, session 7).
"""
import pickle
import sys

import numpy as np
import torch

from mrta_ros.core.rl.agent import resolve_checkpoint
from mrta_ros.core.rl.checkpoint import load_checkpoint
from mrta_ros.core.rl.features import FeatureSpec, collate
from mrta_ros.core.rl.networks import build_networks
from mrta_ros.core.rl.train import regret_from_soft, widen_networks

if len(sys.argv) not in (3, 4):
    sys.exit(__doc__)
torch.set_num_threads(1)
with open(sys.argv[1], "rb") as f:
    doc = pickle.load(f)
if not doc.get("soft"):
    sys.exit(f"{sys.argv[1]}: no soft targets (train with bc_soft_tau > 0)")
lens = [len(r) for r in doc["returns"]]
n_tr = sum(lens[:16])
X = collate(doc["data"]["planner"])
A = torch.as_tensor(doc["actions"]["planner"])
R = regret_from_soft(torch.as_tensor(np.stack(doc["soft"]), dtype=torch.float32))
tr, te = torch.arange(n_tr), torch.arange(n_tr, len(A))


def ev(net, idx):
    with torch.no_grad():
        d, _ = net(**{k: v[idx] for k, v in X.items()})
        g = d.probs.argmax(-1)
        return [round(float(x), 3) for x in ((g == A[idx]).float().mean(), R[idx].gather(1, g[:, None]).mean(),
                                              (d.probs * R[idx]).sum(-1).mean())]


spec = FeatureSpec(layout=sys.argv[2])
nets = []
if len(sys.argv) == 4:
    p0, _e, spec0, _c, _m = load_checkpoint(resolve_checkpoint("mrtagent", sys.argv[3]))
    if spec0.layout != spec.layout:  # a wider layout (e.g. rel -> next): the checkpoint's nets widened
        p0, _e, spec0 = widen_networks(p0, _e, spec0, spec.layout)
    if spec0.layout == spec.layout:
        print("checkpoint as is: train (agree, greedy regret, exp regret)", ev(p0, tr), "test", ev(p0, te))
        nets.append(("checkpoint", p0, 3e-4))
nets += [("fresh16", build_networks(spec, seed=0)[0], 1e-3),
         ("fresh64", build_networks(spec, embed_dim=64, head_hidden=64, seed=0)[0], 1e-3)]
for name, net, lr in nets:
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    g = np.random.default_rng(0)
    for ep in range(30):
        net.train()
        for idx in np.array_split(g.permutation(n_tr), n_tr // 256):
            t = torch.as_tensor(idx)
            d, _ = net(**{k: v[t] for k, v in X.items()})
            loss = (d.probs * R[t]).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
        net.eval()
        if ep % 5 == 4:
            print(name, ep + 1, "train (agree, greedy regret, exp regret)", ev(net, tr), "test", ev(net, te),
                  flush=True)
