"""Training agrivln's compact policy from A2A-format episodes (needs ``agrivln[train]``).

[`train_policy`][] learns by behaviour cloning (the expert action of every 0.2 s decision
time, the instruction as input), scores every epoch on a validation dataset with the replay
protocol, keeps a resumable checkpoint, draws the training curve and exports the best epoch to
ONNX for [`agrivln.agents.CompactAgent`][]:

    from agrivln.train import TrainOptions, train_policy

    result = train_policy(TrainOptions(datasets=(Path("train"),), out=Path("run"), val=Path("val")))
    result.policy  # run/policy.onnx, with run/policy.json beside it
"""

from agrivln.train._data import load_examples, target_actions
from agrivln.train._export import export_policy
from agrivln.train._loop import EpochRecord, TrainResult, replay_score, train_policy
from agrivln.train._model import CompactNet
from agrivln.train._options import TrainError, TrainOptions

__all__ = [
    "CompactNet",
    "EpochRecord",
    "TrainError",
    "TrainOptions",
    "TrainResult",
    "export_policy",
    "load_examples",
    "replay_score",
    "target_actions",
    "train_policy",
]
