"""Re-save a session-9 ``nextt`` training checkpoint in the final ``nextt`` layout (no executor look-ahead).

    python bench/nextt_executor_cols.py runs/distil4/g-nextt-s11-d/model.pt \
        mrta_ros/data/checkpoints/mrtagent-nextt-gaussian-10.pt
    python bench/nextt_executor_cols.py runs/distil4/u-nextt-s12-c/model.pt \
        mrta_ros/data/checkpoints/mrtagent-nextt-uniform-10.pt

The runs of docs/training.md "The timed look-ahead" were trained while layout "nextt" also gave the
executor two continuation columns per robot (cont_regret_j, cont_done_j). They were trained with
``train_agents: planner``, so the executor's weights on those columns stayed exactly zero (this script
checks that and stops otherwise); the layout then dropped them (they cost a second engine call per
decision and could not change a decision). This removes the two zero columns of the executor's robot
encoder, sets the current FeatureSpec of "nextt" and keeps everything else (planner, config, meta), so
the decisions are those of the trained file. ``meta.converted`` records it.
"""
import sys

import torch

from mrta_ros.core.rl.checkpoint import load_checkpoint
from mrta_ros.core.rl.features import FeatureSpec

if len(sys.argv) != 3:
    sys.exit(__doc__)
src, dst = sys.argv[1:]
doc = torch.load(src, map_location="cpu", weights_only=True)
old = doc["feature_spec"]
if old["layout"] != "nextt" or old["executor_robot_names"][-2:] != ["cont_regret", "cont_done"]:
    sys.exit(f"{src}: not a nextt checkpoint with the executor's continuation columns")
spec = FeatureSpec(layout="nextt", time_scale_s=float(old["time_scale_s"]), clip=float(old["clip"]))
key = "robot_enc.net.0.weight"
w = doc["executor_state"][key]
n = spec.executor_robot_dim
if w.shape[1] != n + 2 or torch.count_nonzero(w[:, n:]) != 0:
    sys.exit(f"{src}: the executor's weights on the dropped columns are not all zero")
doc["executor_state"][key] = w[:, :n].clone()
doc["executor_arch"] = dict(doc["executor_arch"], robot_dim=n)
doc["feature_spec"] = spec.to_dict()
doc["meta"] = dict(doc["meta"], converted=f"bench/nextt_executor_cols.py from {src}: executor robot "
                   "columns cont_regret, cont_done (zero weights) removed")
torch.save(doc, dst)
load_checkpoint(dst)  # must load under the current layout
print(f"wrote {dst}: executor robot_dim {n + 2} -> {n}")
