"""Reactive Diffusion Policy (RDP): a slow latent diffusion policy plans action chunks at
~1 Hz, a fast asymmetric tokenizer decodes them step by step with the newest tactile /
force reading at the data rate (24 Hz).

Train on a zarr export (``tactar train DATA.zarr``), run it back in the simulator
(``tactar eval RUN/policy.pt``) or on any :class:`tactar.robot.Robot` with
:class:`PolicyRunner`.
"""

from tactar.policy._data import (
    TCP_OBS,
    FeatureSpec,
    Normalizer,
    WindowSpec,
    to_absolute,
    to_relative,
)
from tactar.policy._planner import PlannerError, PlannerProcess, PlanResult
from tactar.policy._policy import (
    CHECKPOINT_FORMAT,
    ModelConfig,
    Observation,
    Plan,
    PolicyMeta,
    RDPModel,
    RDPPolicy,
    build_model,
    load_checkpoint,
    save_checkpoint,
)
from tactar.policy._reactivity import FeedbackResponse, feedback_response
from tactar.policy._runner import PolicyRunner, RunnerConfig, SensorReadings
from tactar.policy._selection import RolloutSelection, choose_checked
from tactar.policy._sim_eval import EvalConfig, EvalResult, evaluate_in_sim
from tactar.policy._train import TrainConfig, TrainResult, choose_tokenizer, train_rdp

__all__ = [
    "CHECKPOINT_FORMAT",
    "TCP_OBS",
    "EvalConfig",
    "EvalResult",
    "FeatureSpec",
    "FeedbackResponse",
    "ModelConfig",
    "Normalizer",
    "Observation",
    "Plan",
    "PlanResult",
    "PlannerError",
    "PlannerProcess",
    "PolicyMeta",
    "PolicyRunner",
    "RDPModel",
    "RDPPolicy",
    "RolloutSelection",
    "RunnerConfig",
    "SensorReadings",
    "TrainConfig",
    "TrainResult",
    "WindowSpec",
    "build_model",
    "choose_checked",
    "choose_tokenizer",
    "evaluate_in_sim",
    "feedback_response",
    "load_checkpoint",
    "save_checkpoint",
    "to_absolute",
    "to_relative",
    "train_rdp",
]
