"""Re-express a ``bc_cache`` of DAgger labels in another feature layout: the same states, actions and soft targets.

    PYTHONPATH=. python bench/relabel_cache.py runs/distil3/labels-g-next-pi-s11.pkl nextt \
        runs/distil4/labels-g-nextt-pi-s11.pkl
    PYTHONPATH=. python bench/distil_capacity.py runs/distil4/labels-g-nextt-pi-s11.pkl nextt mrtagent-ppo-gaussian-10

A cache written with ``bc_student_init`` (DAgger from the start) holds the states the acting checkpoint
visits greedily on the key's scenario seeds; those are deterministic, so replaying that checkpoint
(key ``student``) on the same seeds visits the same states. Each replayed state is checked against the
cache (the checkpoint's own planner features must equal the cached ones on their common columns, else
the script stops), and the planner / executor inputs of ``layout`` (the executor's for the cached
teacher slot) replace the cached inputs; actions, returns and soft targets are kept. The key's
``feature_spec`` becomes the new layout's, so ``mrta train --set bc_cache=OUT`` with that layout
reuses the file.

Also printed, on all states: how often plan's slot (the cached label) is the greedy student's, BFO's,
and the slot of the least continuation cost J(i, b_i) (core/rl/features.py, layout "nextt"; computed
from the observation alone), i.e. the agreement of the feature's argmin used as a rule.
"""
import pickle
import sys

import numpy as np

from mrta_ros.core.config import ModelConfig, load_model_config
from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.policies import BFOPolicy
from mrta_ros.core.rl.agent import resolve_checkpoint
from mrta_ros.core.rl.checkpoint import load_checkpoint
from mrta_ros.core.rl.features import FeatureSpec, _best_robots, continuation_costs, executor_inputs, planner_inputs
from mrta_ros.core.rl.networks import NumpyNet
from mrta_ros.core.scenario import generate_scenario

if len(sys.argv) != 4:
    sys.exit(__doc__)
src, layout, dst = sys.argv[1:]
with open(src, "rb") as f:
    doc = pickle.load(f)
key = doc["key"]
if not key.get("student"):
    sys.exit(f"{src}: not a DAgger-from-the-start cache (key student empty): its states cannot be replayed")
p0, e0, spec0, _c, _m = load_checkpoint(resolve_checkpoint("mrtagent", key["student"]))
old = FeatureSpec.from_dict(key["feature_spec"])
spec = FeatureSpec(layout=layout, time_scale_s=old.time_scale_s, clip=old.clip)
nets = {"planner": NumpyNet(p0), "executor": NumpyNet(e0)}
cfg = load_model_config(key["model_config"]) if key["model_config"] else ModelConfig()
cfg = cfg.replace(la_length=key["la_length"])
bfo = BFOPolicy()
n_common = min(spec0.task_dim, old.task_dim)
data = {"planner": [], "executor": []}
k = 0
hits = {"student": 0, "bfo": 0, "cont": 0}
for seed in key["seeds"]:
    sc = generate_scenario(dist=key["dist"], n_tasks=key["n_tasks"], n_robots=key["n_robots"], seed=int(seed))
    env = DispatchEnv(sc, cfg)
    obs = env.reset()
    while obs is not None:
        x0 = planner_inputs(obs, spec0)
        cached = doc["data"]["planner"][k]["task_feats"]
        if not np.array_equal(x0.task_feats[:, :n_common], cached[:, :n_common]):
            sys.exit(f"state {k} (seed {seed}) differs from the cache: the replay is not the cached run")
        label = doc["actions"]["planner"][k]
        pn = planner_inputs(obs, spec)
        data["planner"].append(pn.as_dict())
        data["executor"].append(executor_inputs(obs, label, spec, task_feats=pn.task_feats).as_dict())
        slot = int(np.argmax(nets["planner"].logits_value(x0.as_dict())[0]))
        e_in = executor_inputs(obs, slot, spec0, task_feats=x0.task_feats)
        robot = int(np.argmax(nets["executor"].logits_value(e_in.as_dict())[0]))
        b = _best_robots(obs, obs.elig)
        v = np.flatnonzero(obs.task_mask & obs.elig[np.arange(len(b)), b])
        hits["student"] += slot == label
        hits["bfo"] += bfo.choose_task(obs) == label
        hits["cont"] += int(v[np.argmin(continuation_costs(obs, v, b[v]))]) == label
        obs, _, _ = env.step(slot, robot)
        k += 1
    print(f"seed {seed}: {k} states", {h: round(n / k, 3) for h, n in hits.items()}, flush=True)
if k != len(doc["actions"]["planner"]):
    sys.exit(f"replayed {k} states, the cache holds {len(doc['actions']['planner'])}")
out = dict(doc, data=data, key=dict(key, feature_spec=spec.to_dict()))
import os  # noqa: E402

os.makedirs(os.path.dirname(os.path.abspath(dst)), exist_ok=True)
with open(dst, "wb") as f:
    pickle.dump(out, f)
print("agreement with plan's slot over", k, "states:", {h: round(n / k, 3) for h, n in hits.items()})
