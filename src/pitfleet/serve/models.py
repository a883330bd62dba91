"""The service's request and response bodies (pydantic v2): unknown fields are refused, numbers must be finite."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from pitfleet.mine.limits import MAX_TRUCKS
from pitfleet.ranges import MAX_SEED

MAX_EVENTS_PER_BATCH = 5000
"""events in one ``POST /v1/events`` (a batch of 5,000 full events is about 1 MiB, the body limit)"""
MAX_NAME = 64
"""characters of a truck id, truck type, site symbol or material"""
MAX_TIME_S = 7 * 24 * 3600.0
"""largest ``time_s`` of an event: the simulator's longest shift (one week)"""
MAX_SEQ = 2**62
"""largest sequence number (fits SQLite's signed 64-bit integers)"""
MAX_DEADLINE_MS = 10_000
"""longest ``deadline_ms`` of an assignment request"""

STATE_NAMES = ("idle", "travel_empty", "queue_load", "spot", "load", "travel_loaded", "queue_dump", "dump",
               "queue_fuel", "refuel", "broken")

Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME, pattern=r"^[A-Za-z0-9_.:\-]+$")]
Finite = Annotated[float, Field(allow_inf_nan=False, strict=True)]
"""a finite JSON number (strict: ``true`` or ``"1"`` is refused, an integer is taken)"""
StrictInt = Annotated[int, Field(strict=True)]
"""a JSON integer (strict: ``true``, ``1.0`` or ``"1"`` is refused)"""


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class FleetTruck(_Body):
    """One truck of the fleet."""

    id: Name
    type: Name = Field(description="a truck type of the mine")


class Fleet(_Body):
    """``PUT /v1/fleet``: the trucks the FMS will report on (replaces the fleet; event sequences start again)."""

    trucks: list[FleetTruck] = Field(min_length=1, max_length=MAX_TRUCKS)
    seed: int = Field(0, strict=True, ge=0, le=MAX_SEED,
                      description="seeds the policy's own random draws, as the simulator")
    hours: Finite = Field(8.0, gt=0, le=168, description="shift length, hours")


class FleetAck(BaseModel):
    """The fleet as registered."""

    fleet_id: int
    trucks: int


class Event(_Body):
    """One event an FMS reports.

    A truck event (``truck_id`` given) carries what the FMS knows of the truck now: every field given replaces
    the service's value. ``breakdown``/``repair`` with ``site`` and no truck is a shovel's; ``road_closed`` and
    ``road_opened`` name a road-graph ``segment``. Sequence numbers rise per truck (per site for a shovel, one
    stream for roads); a repeated (truck, seq) is a duplicate and is skipped, a lower unseen one is refused.
    """

    seq: int = Field(strict=True, ge=0, le=MAX_SEQ)
    time_s: Finite = Field(ge=0, le=MAX_TIME_S, description="shift time of the event, seconds")
    type: Literal["position", "state", "load", "dump", "breakdown", "repair", "road_closed", "road_opened"]
    truck_id: Name | None = None
    site: Name | None = Field(None, description="where the truck is heading, queued or served; a shovel")
    state: Literal[STATE_NAMES] | None = None  # type: ignore[valid-type]
    cell: tuple[StrictInt, StrictInt] | None = Field(None, description="(row, column) of the truck")
    loaded: bool | None = Field(None, strict=True)
    material: Name | None = None
    eta_s: Finite | None = Field(None, ge=0, le=2 * MAX_TIME_S)
    fuel_l: Finite | None = Field(None, ge=0, le=1e6)
    edge: int | None = Field(None, strict=True, ge=-1, le=10**7,
                             description="directed road-graph edge driven on, -1 none")
    segment: int | None = Field(None, strict=True, ge=0, le=10**7, description="road-graph segment of a road event")


class EventBatch(_Body):
    """``POST /v1/events``."""

    events: list[Event] = Field(min_length=1, max_length=MAX_EVENTS_PER_BATCH)


class EventAck(BaseModel):
    """What happened to a batch: every event in it is either accepted or a duplicate."""

    accepted: int
    duplicates: int
    state_time_s: float


class AssignmentRequest(_Body):
    """``POST /v1/assignments``."""

    truck_id: Name
    deadline_ms: int | None = Field(None, strict=True, ge=1, le=MAX_DEADLINE_MS,
                                    description="answer within this many ms (default: the service's)")


class Assignment(BaseModel):
    """Where a truck goes next and why."""

    decision_id: int
    truck_id: str
    site: str | None = Field(description="null: the truck waits where it is and asks again")
    route: int = Field(description="index of the alternative route, 0 = fastest")
    eta_s: float | None
    source: Literal["policy", "fallback", "override", "off"]
    reason: str | None = Field(description="why the fallback or no decision answered")
    use_own_rule: bool = Field(description="shadow or off mode: the FMS dispatches by its own rule")
    mode: str
    policy: str
    policy_version: str
    state_time_s: float
    state_age_ms: float
    latency_ms: float


class ModeRequest(_Body):
    """``POST /v1/mode``."""

    mode: Literal["active", "shadow", "off"]


class Override(_Body):
    """``POST /v1/overrides``: the truck's next assignment is this site (a controller's manual override)."""

    truck_id: Name
    site: Name
    route: int = Field(0, strict=True, ge=0, le=16)


class ModelInfo(BaseModel):
    """``GET /v1/models``."""

    policy: str
    kind: Literal["dispatcher", "checkpoint"]
    version: str
    sha256: str | None
    fallback: str
    mine: str
    mine_digest: str


class Problem(BaseModel):
    """An error (``application/problem+json``, RFC 9457)."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str
    field: str | None = None
