"""Request and response bodies of the REST API (pydantic v2)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, HttpUrl

from sim_scenes.dataset import Placement
from sim_scenes.schema import SLUG

StudyName = Annotated[str, Field(pattern=SLUG, max_length=100)]
SceneId = Annotated[str, Field(pattern=SLUG, max_length=100)]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


# --- participants ----------------------------------------------------------------------------


class EnrolIn(_In):
    external_id: Annotated[str, Field(min_length=1, max_length=200)] | None = Field(
        None, description="e.g. a Prolific PID; the same id enrols the same participant again"
    )
    consent: Literal[True] = Field(description="must be true: nobody is enrolled without consent")
    simulated: bool = Field(False, description="set by `tidysim simulate`; marks generated participants")


class EnrolOut(BaseModel):
    participant_id: str
    token: str = Field(description="bearer token for the participant endpoints; shown once")
    study: str


class HandoffIn(_In):
    kind: Literal["participant", "rater"] = Field(description="a rater ticket never opens a participant session")
    ticket: Annotated[str, Field(min_length=1, max_length=100)] = Field(description="from the 3D app's link; single use")


class HandoffOut(BaseModel):
    study: str = Field(description="empty for a rater")
    token: str = Field(description="the participant or rater token the ticket was issued for")


class SaveIn(_In):
    seq: Annotated[int, Field(ge=1, le=2**31 - 1, description="client sequence number, increasing per scene")]
    placements: Annotated[list[Placement], Field(max_length=64)]


class SaveOut(BaseModel):
    seq: int
    revision: int
    applied: bool = Field(description="false: a replay or out-of-order save, nothing changed")
    state: Literal["draft", "submitted"]


class ArrangementOut(BaseModel):
    scene: str
    scene_version: int
    state: Literal["draft", "submitted"]
    seq: int
    revision: int
    placements: list[Placement]


class SceneProgress(BaseModel):
    scene: str
    title: str
    state: Literal["todo", "draft", "submitted"]
    revision: int


class ParticipantMe(BaseModel):
    participant_id: str
    study: str
    study_title: str
    instructions: str
    state: str
    scenes: list[SceneProgress]
    next_scene: str | None


class SceneWithDraft(BaseModel):
    scene: dict[str, Any] | None = Field(description="scene definition (sim_scenes schema); null when all done")
    position: int | None = Field(None, description="0-based index of the scene in the study")
    total: int
    arrangement: ArrangementOut | None


class FinishOut(BaseModel):
    completion_code: str | None
    redirect_url: str | None


# --- researchers -----------------------------------------------------------------------------


class StudyIn(_In):
    name: StudyName
    title: Annotated[str, Field(max_length=200)] = ""
    scenes: Annotated[list[SceneId], Field(min_length=1, max_length=20)]
    consent_text: Annotated[str, Field(max_length=20000)] = ""
    instructions: Annotated[str, Field(max_length=20000)] = ""
    completion_code: Annotated[str, Field(max_length=100)] | None = None
    redirect_url: HttpUrl | None = None
    status: Literal["open", "closed"] = "open"


class StudyPatch(_In):
    """Only the fields sent change. Fields the study cannot be without take no null (a 422, not a
    half-cleared study); completion code and redirect URL may be cleared with null."""

    title: Annotated[str, Field(max_length=200)] = None  # type: ignore[assignment]
    scenes: Annotated[list[SceneId], Field(min_length=1, max_length=20)] = None  # type: ignore[assignment]
    consent_text: Annotated[str, Field(max_length=20000)] = None  # type: ignore[assignment]
    instructions: Annotated[str, Field(max_length=20000)] = None  # type: ignore[assignment]
    completion_code: Annotated[str, Field(max_length=100)] | None = None
    redirect_url: HttpUrl | None = None
    status: Literal["open", "closed"] = None  # type: ignore[assignment]


class StudyOut(BaseModel):
    name: str
    title: str
    scenes: list[str]
    consent_text: str
    instructions: str
    completion_code: str | None
    redirect_url: str | None
    status: str
    created_at: datetime
    participants: int


class SceneSummary(BaseModel):
    id: str
    version: int
    title: str
    kind: str
    objects: int


class ParticipantSummary(BaseModel):
    participant_id: str
    external_id: str | None
    state: str
    simulated: bool
    started_at: datetime
    finished_at: datetime | None
    scenes_submitted: int
    scenes_total: int


class ImportOut(BaseModel):
    study: str
    participants: int
    arrangements: int


# --- predictions ----------------------------------------------------------------------------

Size = tuple[
    Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)],
    Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)],
    Annotated[float, Field(gt=0, le=5, allow_inf_nan=False)],
]
MAX_TARGET_OBJECTS = 40


class ExampleIn(_In):
    scene: SceneId
    placements: Annotated[list[Placement], Field(min_length=1, max_length=64)]


class TargetObject(_In):
    name: Annotated[str, Field(min_length=1, max_length=100, description="e.g. 'coffee mug'; any words in the vocabulary")]
    size: Size | None = Field(None, description="footprint x, y and height in metres")


class TargetIn(_In):
    scene: SceneId | None = Field(None, description="a catalogue scene: place all of its objects")
    objects: Annotated[list[TargetObject], Field(min_length=1, max_length=MAX_TARGET_OBJECTS)] | None = None
    surface: tuple[Annotated[float, Field(gt=0, le=10)], Annotated[float, Field(gt=0, le=10)]] | None = Field(
        None, description="width, depth (m) of the surface for an object list (default 1.2 x 0.8)"
    )


class PredictIn(_In):
    study: StudyName = Field(description="whose models to use")
    method: Annotated[str, Field(max_length=100)] | None = Field(None, description="default: the study's active model")
    participant_id: Annotated[str, Field(max_length=40)] | None = Field(
        None, description="use this participant's submitted arrangements as the examples"
    )
    examples: Annotated[list[ExampleIn], Field(max_length=10)] | None = Field(
        None, description="the user's example arrangements, e.g. observed by a robot"
    )
    target: TargetIn


class PosedObject(BaseModel):
    object: str
    name: str
    x: float
    y: float
    yaw: float


class PredictOut(BaseModel):
    study: str
    method: str
    model_version: int
    poses: list[PosedObject]


class ModelVersionOut(BaseModel):
    version: int
    method: str
    scenes: list[str]
    active: bool
    dataset_hash: str
    metrics: dict[str, Any]
    created_at: datetime


# --- rating study ---------------------------------------------------------------------------

RATED_EXPERIMENTS = ("known-scene", "unseen-object", "new-scene")


class RatingRoundIn(_In):
    name: StudyName = Field(description="a name for the round, unique")
    model_version: Annotated[int, Field(ge=1, le=2**31 - 1)] | None = Field(
        None, description="a NeatNet version of the study (default: the active one)"
    )
    participants: Annotated[list[Annotated[str, Field(max_length=40)]], Field(min_length=1, max_length=200)] | None = Field(
        None, description="test participants who will rate (default: the model's held-out test participants)"
    )
    experiments: list[Literal["known-scene", "unseen-object", "new-scene"]] | None = None
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0


class RaterOut(BaseModel):
    rater_id: str
    participant_id: str
    token: str = Field(description="the rater's bearer token; shown once")
    items: int


class RatingRoundOut(BaseModel):
    name: str
    study: str
    model_version: int
    raters: list[RaterOut]


class RatingItemOut(BaseModel):
    """What a rater sees: an arrangement to rate. Never the method that made it."""

    item_id: str
    position: int
    scene: dict[str, Any]
    placements: list[Placement]
    rating: float | None
    seq: int = Field(0, description="seq of the stored rating: the next PUT must send a higher one")


class RaterItems(BaseModel):
    round: str
    state: str
    question: str
    items: list[RatingItemOut]


class RatingIn(_In):
    seq: Annotated[int, Field(ge=1, le=2**31 - 1)]
    rating: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False, description="0 untidy ... 10 perfectly tidy")]


class RatingOut(BaseModel):
    item_id: str
    seq: int
    rating: float | None
    applied: bool


class RatingCell(BaseModel):
    experiment: str
    scene: str
    method: str
    n: int
    mean: float | None
    sd: float | None


class RatingResults(BaseModel):
    round: str
    raters: int
    raters_finished: int
    cells: list[RatingCell]
    neatnet_above_pose_graph: float | None = Field(
        description="share of raters whose mean NeatNet rating beats their mean Pose-Graph rating (known scenes)"
    )
