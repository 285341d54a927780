from selftransfer.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class IntersectionMethod(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    INTERSECTION_METHOD_UNSPECIFIED: _ClassVar[IntersectionMethod]
    INTERSECTION_METHOD_SAMPLED: _ClassVar[IntersectionMethod]
    INTERSECTION_METHOD_GAUSSIAN_PRODUCT: _ClassVar[IntersectionMethod]
    INTERSECTION_METHOD_MIN: _ClassVar[IntersectionMethod]
    INTERSECTION_METHOD_PPR: _ClassVar[IntersectionMethod]

class ActionSource(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ACTION_SOURCE_UNSPECIFIED: _ClassVar[ActionSource]
    ACTION_SOURCE_ADVISOR: _ClassVar[ActionSource]
    ACTION_SOURCE_LEARNER: _ClassVar[ActionSource]
    ACTION_SOURCE_PRODUCT: _ClassVar[ActionSource]
INTERSECTION_METHOD_UNSPECIFIED: IntersectionMethod
INTERSECTION_METHOD_SAMPLED: IntersectionMethod
INTERSECTION_METHOD_GAUSSIAN_PRODUCT: IntersectionMethod
INTERSECTION_METHOD_MIN: IntersectionMethod
INTERSECTION_METHOD_PPR: IntersectionMethod
ACTION_SOURCE_UNSPECIFIED: ActionSource
ACTION_SOURCE_ADVISOR: ActionSource
ACTION_SOURCE_LEARNER: ActionSource
ACTION_SOURCE_PRODUCT: ActionSource

class InfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class InfoResponse(_message.Message):
    __slots__ = ("env", "obs_dim", "act_dim", "advisor_version", "methods", "default_candidates", "max_candidates", "max_states_per_request", "max_message_bytes", "advisor_origin", "max_candidates_per_request")
    ENV_FIELD_NUMBER: _ClassVar[int]
    OBS_DIM_FIELD_NUMBER: _ClassVar[int]
    ACT_DIM_FIELD_NUMBER: _ClassVar[int]
    ADVISOR_VERSION_FIELD_NUMBER: _ClassVar[int]
    METHODS_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    MAX_CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    MAX_STATES_PER_REQUEST_FIELD_NUMBER: _ClassVar[int]
    MAX_MESSAGE_BYTES_FIELD_NUMBER: _ClassVar[int]
    ADVISOR_ORIGIN_FIELD_NUMBER: _ClassVar[int]
    MAX_CANDIDATES_PER_REQUEST_FIELD_NUMBER: _ClassVar[int]
    env: _common_pb2.EnvSpec
    obs_dim: int
    act_dim: int
    advisor_version: int
    methods: _containers.RepeatedScalarFieldContainer[IntersectionMethod]
    default_candidates: int
    max_candidates: int
    max_states_per_request: int
    max_message_bytes: int
    advisor_origin: str
    max_candidates_per_request: int
    def __init__(self, env: _Optional[_Union[_common_pb2.EnvSpec, _Mapping]] = ..., obs_dim: _Optional[int] = ..., act_dim: _Optional[int] = ..., advisor_version: _Optional[int] = ..., methods: _Optional[_Iterable[_Union[IntersectionMethod, str]]] = ..., default_candidates: _Optional[int] = ..., max_candidates: _Optional[int] = ..., max_states_per_request: _Optional[int] = ..., max_message_bytes: _Optional[int] = ..., advisor_origin: _Optional[str] = ..., max_candidates_per_request: _Optional[int] = ...) -> None: ...

class IntersectRequest(_message.Message):
    __slots__ = ("observations", "learner_mean", "learner_log_std", "method", "candidates", "psi", "seed", "request_id")
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    LEARNER_MEAN_FIELD_NUMBER: _ClassVar[int]
    LEARNER_LOG_STD_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    PSI_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    observations: _containers.RepeatedScalarFieldContainer[float]
    learner_mean: _containers.RepeatedScalarFieldContainer[float]
    learner_log_std: _containers.RepeatedScalarFieldContainer[float]
    method: IntersectionMethod
    candidates: int
    psi: float
    seed: int
    request_id: int
    def __init__(self, observations: _Optional[_Iterable[float]] = ..., learner_mean: _Optional[_Iterable[float]] = ..., learner_log_std: _Optional[_Iterable[float]] = ..., method: _Optional[_Union[IntersectionMethod, str]] = ..., candidates: _Optional[int] = ..., psi: _Optional[float] = ..., seed: _Optional[int] = ..., request_id: _Optional[int] = ...) -> None: ...

class IntersectResponse(_message.Message):
    __slots__ = ("actions", "sources", "accepted_index", "examined", "advisor_version", "request_id", "accepted_argmax")
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    SOURCES_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_INDEX_FIELD_NUMBER: _ClassVar[int]
    EXAMINED_FIELD_NUMBER: _ClassVar[int]
    ADVISOR_VERSION_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_ARGMAX_FIELD_NUMBER: _ClassVar[int]
    actions: _containers.RepeatedScalarFieldContainer[float]
    sources: _containers.RepeatedScalarFieldContainer[ActionSource]
    accepted_index: _containers.RepeatedScalarFieldContainer[int]
    examined: _containers.RepeatedScalarFieldContainer[int]
    advisor_version: int
    request_id: int
    accepted_argmax: _containers.RepeatedScalarFieldContainer[bool]
    def __init__(self, actions: _Optional[_Iterable[float]] = ..., sources: _Optional[_Iterable[_Union[ActionSource, str]]] = ..., accepted_index: _Optional[_Iterable[int]] = ..., examined: _Optional[_Iterable[int]] = ..., advisor_version: _Optional[int] = ..., request_id: _Optional[int] = ..., accepted_argmax: _Optional[_Iterable[bool]] = ...) -> None: ...

class StreamError(_message.Message):
    __slots__ = ("code", "message")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: int
    message: str
    def __init__(self, code: _Optional[int] = ..., message: _Optional[str] = ...) -> None: ...

class IntersectStreamResponse(_message.Message):
    __slots__ = ("request_id", "response", "error")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    RESPONSE_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    request_id: int
    response: IntersectResponse
    error: StreamError
    def __init__(self, request_id: _Optional[int] = ..., response: _Optional[_Union[IntersectResponse, _Mapping]] = ..., error: _Optional[_Union[StreamError, _Mapping]] = ...) -> None: ...

class SampleActionsRequest(_message.Message):
    __slots__ = ("observation", "count", "seed")
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    COUNT_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    observation: _containers.RepeatedScalarFieldContainer[float]
    count: int
    seed: int
    def __init__(self, observation: _Optional[_Iterable[float]] = ..., count: _Optional[int] = ..., seed: _Optional[int] = ...) -> None: ...

class SampleActionsResponse(_message.Message):
    __slots__ = ("actions", "advisor_version")
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    ADVISOR_VERSION_FIELD_NUMBER: _ClassVar[int]
    actions: _containers.RepeatedScalarFieldContainer[float]
    advisor_version: int
    def __init__(self, actions: _Optional[_Iterable[float]] = ..., advisor_version: _Optional[int] = ...) -> None: ...

class ActRequest(_message.Message):
    __slots__ = ("observations", "deterministic", "seed")
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    DETERMINISTIC_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    observations: _containers.RepeatedScalarFieldContainer[float]
    deterministic: bool
    seed: int
    def __init__(self, observations: _Optional[_Iterable[float]] = ..., deterministic: _Optional[bool] = ..., seed: _Optional[int] = ...) -> None: ...

class ActResponse(_message.Message):
    __slots__ = ("actions", "mean", "log_std", "advisor_version")
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    MEAN_FIELD_NUMBER: _ClassVar[int]
    LOG_STD_FIELD_NUMBER: _ClassVar[int]
    ADVISOR_VERSION_FIELD_NUMBER: _ClassVar[int]
    actions: _containers.RepeatedScalarFieldContainer[float]
    mean: _containers.RepeatedScalarFieldContainer[float]
    log_std: _containers.RepeatedScalarFieldContainer[float]
    advisor_version: int
    def __init__(self, actions: _Optional[_Iterable[float]] = ..., mean: _Optional[_Iterable[float]] = ..., log_std: _Optional[_Iterable[float]] = ..., advisor_version: _Optional[int] = ...) -> None: ...

class LoadAdvisorRequest(_message.Message):
    __slots__ = ("snapshot", "torchscript", "version")
    SNAPSHOT_FIELD_NUMBER: _ClassVar[int]
    TORCHSCRIPT_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    snapshot: bytes
    torchscript: bytes
    version: int
    def __init__(self, snapshot: _Optional[bytes] = ..., torchscript: _Optional[bytes] = ..., version: _Optional[int] = ...) -> None: ...

class LoadAdvisorResponse(_message.Message):
    __slots__ = ("advisor_version", "previous_version")
    ADVISOR_VERSION_FIELD_NUMBER: _ClassVar[int]
    PREVIOUS_VERSION_FIELD_NUMBER: _ClassVar[int]
    advisor_version: int
    previous_version: int
    def __init__(self, advisor_version: _Optional[int] = ..., previous_version: _Optional[int] = ...) -> None: ...
