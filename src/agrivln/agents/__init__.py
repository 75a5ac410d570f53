"""Agents: AgriVLN (Subtask List + decision making), the paper's baselines, the registry.

``make_agent("agrivln", llm=..., vlm=...)`` gives a fresh agent for one episode;
[`METHOD_TABLE`][] holds every method (its factory, the models it needs, its modules and
its description; [`METHODS`][] names them, [`method_info`][] gives one entry),
[`check_agent`][] is the conformance check every agent passes, and [`ScriptedModel`][]
is an in-process chat model that answers from a script. See docs/agents.md.
"""

from agrivln.agents._base import (
    Agent,
    Decision,
    EpisodeStart,
    require_agent,
)
from agrivln.agents._baselines import BlindAgent, BlindFit, ExpertAgent, fit_blind_steps
from agrivln.agents._check import (
    AgentCheckError,
    CheckReport,
    check_agent,
    check_agent_async,
)
from agrivln.agents._compact import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    SHIPPED_CHECKPOINTS,
    CompactAgent,
    CompactCheckpointError,
    CompactPolicy,
    encode_instruction,
    frame_tensor,
    instruction_tokens,
    shipped_checkpoint,
)
from agrivln.agents._decompose import Decomposition, split_instruction
from agrivln.agents._depth_hint import DepthHint
from agrivln.agents._insert_mistakes import make_mistake_dataset
from agrivln.agents._language import REPLY_TAGS
from agrivln.agents._mistakes import ReadCheck, read_check
from agrivln.agents._options import AgentOptions
from agrivln.agents._prompts import (
    PromptError,
    PromptSet,
    PromptTemplate,
    list_prompts,
    load_prompt,
    load_prompt_folder,
)
from agrivln.agents._read_decision import ReadDecision, read_decision
from agrivln.agents._read_subtasks import ReadSubtasks, read_plain_list
from agrivln.agents._record import AgentRecord, DeclaredRecord, declared
from agrivln.agents._registry import (
    DEFAULT_DEPTH_ESTIMATOR,
    METHOD_TABLE,
    METHODS,
    MODULES,
    AgentParts,
    MethodInfo,
    make_agent,
    method_info,
    method_options,
    methods_using,
    perception_settings,
    uses_translator,
)
from agrivln.agents._scripted import ScriptedModel
from agrivln.agents._subtasks import (
    ChangeResult,
    StateChange,
    StepResult,
    Subtask,
    SubtaskList,
    apply_changes,
    check_state_sequence,
    check_transition,
)
from agrivln.agents._translate import ReadTranslation, read_translation
from agrivln.agents._traversability import AlarmSettings, TraversabilityAlarm, alarm_fires

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "DEFAULT_DEPTH_ESTIMATOR",
    "METHODS",
    "METHOD_TABLE",
    "MODULES",
    "REPLY_TAGS",
    "SHIPPED_CHECKPOINTS",
    "Agent",
    "AgentCheckError",
    "AgentOptions",
    "AgentParts",
    "AgentRecord",
    "AlarmSettings",
    "BlindAgent",
    "BlindFit",
    "ChangeResult",
    "CheckReport",
    "CompactAgent",
    "CompactCheckpointError",
    "CompactPolicy",
    "Decision",
    "DeclaredRecord",
    "Decomposition",
    "DepthHint",
    "EpisodeStart",
    "ExpertAgent",
    "MethodInfo",
    "PromptError",
    "PromptSet",
    "PromptTemplate",
    "ReadCheck",
    "ReadDecision",
    "ReadSubtasks",
    "ReadTranslation",
    "ScriptedModel",
    "StateChange",
    "StepResult",
    "Subtask",
    "SubtaskList",
    "TraversabilityAlarm",
    "alarm_fires",
    "apply_changes",
    "check_agent",
    "check_agent_async",
    "check_state_sequence",
    "check_transition",
    "declared",
    "encode_instruction",
    "fit_blind_steps",
    "frame_tensor",
    "instruction_tokens",
    "list_prompts",
    "load_prompt",
    "load_prompt_folder",
    "make_agent",
    "make_mistake_dataset",
    "method_info",
    "method_options",
    "methods_using",
    "perception_settings",
    "read_check",
    "read_decision",
    "read_plain_list",
    "read_translation",
    "require_agent",
    "shipped_checkpoint",
    "split_instruction",
    "uses_translator",
]
