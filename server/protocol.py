"""The wire contract of pushpick: key expressions, message models, encodings, liveliness.

This module imports pydantic and the standard library only, never the rest of the project:
every process (orchestrator, workers, cells, dashboard, a real hardware driver) depends on it
and on nothing else of ours.

Conventions (DESIGN.md): SI units (m, s, rad, N, kg); world frame W has z up and the table at
z = 0; poses are ``X_AB`` (pose of B in A); a planar pose is (x, y, θ) of a body in W.
Messages are JSON on the wire (``encode``/``decode``); bulk arrays travel as raw little-endian
bytes with a small JSON header in the attachment (``ArrayHeader``).
"""

from __future__ import annotations

import math
import os
import socket
from enum import StrEnum
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

SCHEMA_VERSION = 1

# ---------------------------------------------------------------------------------------------
# Key expressions: pushpick/<cell>/<role>/<topic>; liveliness pushpick/alive/<cell>/<role>/<id>
# ---------------------------------------------------------------------------------------------

ROOT = "pushpick"
ROLES = ("cell", "perception", "control", "orchestrator", "dashboard", "sim")


def key(cell: str, role: str, topic: str) -> str:
    """The key of ``topic`` served by ``role`` in ``cell`` (``*`` wildcards allowed)."""
    return f"{ROOT}/{cell}/{role}/{topic}"


def sim_truth_key(cell: str) -> str:
    """``pushpick/<cell>/sim/truth``: a simulator's ground truth (metrics, recordings, the
    dashboard's truth overlay). No worker subscribes to it: a robot cell has no such key."""
    return key(cell, "sim", SIM_TRUTH)


def alive_key(cell: str, role: str, ident: str) -> str:
    """Liveliness token of one process (no ``@`` chunk, so ``**`` matches it)."""
    return f"{ROOT}/alive/{cell}/{role}/{ident}"


def process_ident(role: str) -> str:
    """A liveliness id unique to this process: role, host and pid (no ``/`` or ``*`` in it)."""
    host = socket.gethostname().replace("/", "_").replace("*", "_") or "host"
    return f"{role}-{host}-{os.getpid()}"


ALIVE_ALL = f"{ROOT}/alive/**"
ESTOP_ALL = f"{ROOT}/all/estop"


def estop_key(cell: str) -> str:
    """Broadcast e-stop of one cell (``estop_key("all")`` is every cell); never dropped."""
    return f"{ROOT}/{cell}/estop"


def estop_release_key(cell: str, subject: str) -> str:
    """The release query of ``cell``'s latch by ``subject``: the releaser's bus user name is the
    last chunk, and the router's access control lets each user query only its own."""
    return f"{ROOT}/{cell}/cell/{CELL_ESTOP_RELEASE}/{subject}"


def release_subject(k: str) -> str | None:
    """The subject chunk of an e-stop release key; "" when the key has none (an unauthenticated
    bus), None when it is not a single plain chunk (a wildcard names nobody)."""
    head, sep, tail = k.partition(f"/cell/{CELL_ESTOP_RELEASE}")
    if not sep:
        return None
    if tail == "":
        return ""
    subject = tail.removeprefix("/")
    if not subject or "/" in subject or "*" in subject or "$" in subject:
        return None
    return subject


def alive_selector(cell: str = "*", role: str = "*") -> str:
    """Liveliness selector for the tokens of ``role`` in ``cell`` (wildcards by default)."""
    return f"{ROOT}/alive/{cell}/{role}/*"


# Topics per role (the full key is key(cell, role, topic)). Every key of the bus is here.
CELL_INFO = "info"  # query -> CellInfo
CELL_STATE = "state"  # pub, latest wins -> CellState
CELL_CMD = "cmd"  # pub, never dropped <- CellCommand
CELL_FRAME = "frame"  # query -> one payload of raw arrays, FrameHeader in the attachment
CELL_CAMERA = "camera"  # pub at the camera rate (cell clock) -> raw arrays, FrameHeader attached
CELL_ESTOP = "estop"  # query <- EstopRequest, answered once motion is latched off -> EstopReply
CELL_ESTOP_RELEASE = "estop/release"  # query <- EstopReleaseRequest -> EstopReply
PERCEPTION_ESTIMATE = "estimate"  # query <- EstimateRequest -> SceneEstimateMsg
PERCEPTION_TRACK = "track"  # pub, one per camera frame while tracking -> TrackMsg
PERCEPTION_TRACK_START = "track/start"  # query <- TrackRequest -> TrackMsg (the first estimate)
SIM_TRUTH = "truth"  # role "sim": pub -> SimTruthMsg; simulators only, never read by a worker
CONTROL_PLAN = "plan"  # query <- PlanRequest -> PlanReply
CONTROL_EXECUTE = "execute"  # query <- ExecuteRequest -> ExecuteAck (at once)
CONTROL_TELEMETRY = "telemetry"  # pub -> TelemetryMsg, every control period
CONTROL_RESULT = "result"  # pub -> ExecResultMsg, once per execution
CONTROL_STOP = "stop"  # query <- StopRequest -> ExecuteAck
HEALTH = "health"  # query (every role) -> HealthMsg


def parse_alive_key(k: str) -> tuple[str, str, str] | None:
    """(cell, role, id) of a liveliness key, or None when it is not one."""
    parts = k.split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[1] != "alive":
        return None
    return parts[2], parts[3], parts[4]


# ---------------------------------------------------------------------------------------------
# Base message
# ---------------------------------------------------------------------------------------------


# Every model refuses NaN and ±Infinity: JSON has neither, the store and the recorder could not
# keep them, and a non-finite number in a command or a target is never meaningful.
STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

# Bounds of the REST inputs (they show in the OpenAPI): an id or a name, a planar coordinate.
NAME_MAX = 64
COORD_MAX_M = 100.0  # |x|, |y| of a planar pose in W; a table is a metre or two
ANGLE_MAX_RAD = 100.0  # |θ|; an unwrapped angle may exceed 2π, not by this much
WAYPOINTS_MAX = 100


class Msg(BaseModel):
    """Base of every wire message: carries the schema version, forbids unknown fields."""

    model_config = ConfigDict(
        extra="forbid", populate_by_name=True, frozen=True, allow_inf_nan=False
    )
    schema_version: int = Field(default=SCHEMA_VERSION, alias="schema")


M = TypeVar("M", bound=BaseModel)


class SchemaMismatch(ValueError):
    """A message of a schema version this process does not know."""


def encode(msg: BaseModel) -> bytes:
    """The JSON bytes of a wire message (field aliases, as every peer reads them)."""
    return msg.model_dump_json(by_alias=True).encode()


def decode(model: type[M], payload: bytes | str) -> M:
    """Parse ``payload`` as ``model``; refuse an unknown schema version with a clear error."""
    out = model.model_validate_json(payload)
    version = getattr(out, "schema_version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise SchemaMismatch(
            f"{model.__name__}: schema {version}, this process speaks {SCHEMA_VERSION}"
        )
    return out


def json_safe(obj: Any) -> Any:
    """``obj`` with NaN/inf floats replaced by None (JSON has neither; Foxglove refuses them)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


class ArrayHeader(Msg):
    """JSON header (in the attachment) of a raw little-endian array payload."""

    dtype: Literal["uint8", "uint16", "float32", "float64"]
    shape: list[int]
    encoding: str = Field(description="e.g. 'rgb8', 'depth_m_f32'")
    stamp_s: float
    frame: str = Field(description="frame of the data, e.g. 'C' for the camera")
    offset: int = Field(default=0, ge=0, description="byte offset of this array in the payload")


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------

Coord = Annotated[float, Field(ge=-COORD_MAX_M, le=COORD_MAX_M)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Point2 = Annotated[list[Coord], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]


class Pose2D(BaseModel):
    """Planar pose (x, y in m, θ in rad) of a body in the world frame W."""

    model_config = STRICT
    x: float = Field(ge=-COORD_MAX_M, le=COORD_MAX_M)
    y: float = Field(ge=-COORD_MAX_M, le=COORD_MAX_M)
    theta: float = Field(ge=-ANGLE_MAX_RAD, le=ANGLE_MAX_RAD)


class Pose3D(BaseModel):
    """Pose X_WB: position in m and unit quaternion (w, x, y, z)."""

    model_config = STRICT
    p: Vec3
    q_wxyz: Annotated[list[float], Field(min_length=4, max_length=4)]


# ---------------------------------------------------------------------------------------------
# Perception
# ---------------------------------------------------------------------------------------------

ObjectKind = Literal["apple", "brick", "crate"]


class ObjectEstimateMsg(BaseModel):
    model_config = STRICT
    id: str
    kind: ObjectKind
    X_WO: Pose3D
    size_m: Vec3 = Field(description="extents of the object's box in its own frame, m")
    confidence: float = Field(ge=0.0, le=1.0)
    success: bool = True
    reason: str = ""
    refined: bool = False


class SceneEstimateMsg(Msg):
    cell: str
    stamp_s: float
    objects: list[ObjectEstimateMsg]
    success: bool
    reason: str = ""
    X_WC: Pose3D | None = Field(default=None, description="camera pose used for this estimate")


# ---------------------------------------------------------------------------------------------
# Plans
# ---------------------------------------------------------------------------------------------


class GraspCandidateMsg(BaseModel):
    model_config = STRICT
    X_WG: Pose3D = Field(description="pre-grasp pose of the gripper G")
    azimuth_rad: float
    elevation_rad: float
    feasible: bool
    clearance_m: float | None = Field(
        description="closest obstacle distance, m (null: not measured, e.g. outside the workspace)"
    )
    blocked_by: list[str] = Field(default_factory=list)
    reason: str = ""


class GraspPlanMsg(Msg):
    target_id: str
    candidates: list[GraspCandidateMsg]
    chosen: int | None = Field(default=None, description="index into candidates, None if blocked")
    width_m: float | None = None
    success: bool
    reason: str = ""


class OutcomeBand(BaseModel):
    """Monte-Carlo predictions of a push: slider trajectories, the fraction that succeeds and
    its confidence interval."""

    model_config = STRICT
    trajectories: list[list[Pose2D]]
    success_fraction: float = Field(ge=0.0, le=1.0)
    success_interval: tuple[Fraction, Fraction] | None = Field(
        default=None,
        description="95 % Wilson score interval (low, high) of success_fraction; None without runs",
    )
    runs: int
    collides_with: list[str] = Field(default_factory=list)

    @model_validator(mode="after")
    def _interval_ordered(self) -> OutcomeBand:
        iv = self.success_interval
        if iv is not None and iv[0] > iv[1]:
            raise ValueError("success_interval must be (low, high) with low <= high")
        return self


class PushPlanMsg(Msg):
    object_id: str
    start: Pose2D
    target: Pose2D
    pusher_start_W: Vec2
    waypoints_W: list[Vec2]
    pusher_path_W: list[Vec2]
    predicted: list[Pose2D]
    band: OutcomeBand | None = None
    push_length_m: float
    expected_duration_s: float
    flagged: bool = False
    flag_reason: str = ""
    success: bool
    reason: str = ""
    size_m: Vec2 | None = Field(
        default=None, description="footprint (x, y extents in the object's frame) the MPC uses"
    )


class AssemblyPlanMsg(Msg):
    """A meso-scale peg-in-slot plan: the planner's ``.as_dict()`` (SI units) for approval."""

    success: bool
    reason: str = ""
    plan: dict[str, Any] = Field(default_factory=dict)


class PickPlanMsg(Msg):
    """What an operator approves: a grasp, or a push that makes one feasible."""

    target_id: str
    grasp: GraspPlanMsg
    push: PushPlanMsg | None = None
    success: bool
    reason: str = ""


# ---------------------------------------------------------------------------------------------
# Execution
# ---------------------------------------------------------------------------------------------

Mode = Literal["ST", "SL", "SR"]


class TelemetryMsg(Msg):
    """One MPC control period (published every period during a push)."""

    job_id: str
    seq: int
    t_s: float
    x: list[float | None] = Field(
        max_length=4, description="[x, y, θ, p_y] measured (null: not measured)"
    )
    x_ref: list[float | None] = Field(max_length=4)
    u: Vec2 = Field(description="[v_n, v_t] slider-frame pusher velocity, m/s")
    mode: Mode
    costs: dict[str, float | None]
    statuses: dict[str, str]
    solve_ms: float
    progress: float = Field(ge=0.0, le=1.0)


class ExecResultMsg(Msg):
    job_id: str
    success: bool
    reason: str
    duration_s: float
    final: Pose2D | None = None
    details: dict[str, Any] = Field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# Jobs (REST and bus)
# ---------------------------------------------------------------------------------------------


class JobState(StrEnum):
    queued = "queued"
    perceiving = "perceiving"
    planning = "planning"
    awaiting_approval = "awaiting_approval"
    executing = "executing"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"
    rejected = "rejected"
    estopped = "estopped"


TERMINAL_STATES = frozenset(
    {JobState.succeeded, JobState.failed, JobState.cancelled, JobState.rejected, JobState.estopped}
)

ApprovalPolicy = Literal["operator", "auto"]


class PickJobSpec(BaseModel):
    model_config = STRICT
    kind: Literal["pick"] = "pick"
    target: str = Field(
        default="auto",
        min_length=1,
        max_length=NAME_MAX,
        description="fruit id from the scene estimate, or 'auto'",
    )
    max_pushes: int = Field(default=3, ge=0, le=10)


# The push planner translates the object along straight legs and keeps its orientation
# (control_worker/push/planner.py ``plan_to``: the target pose is (x, y, ψ_now)); it has no
# rotation primitive, so a requested θ could not be honoured and is refused rather than ignored.
PUSH_THETA_REFUSED = (
    "a push target's theta cannot be honoured: the push planner translates the object and "
    "keeps its current orientation; omit theta (or send null)"
)


class PushTarget(BaseModel):
    """Where a push job moves the object: a position in W (m); its orientation is kept."""

    model_config = STRICT
    x: float = Field(ge=-COORD_MAX_M, le=COORD_MAX_M)
    y: float = Field(ge=-COORD_MAX_M, le=COORD_MAX_M)
    theta: None = Field(
        default=None,
        description="must be null or absent: a push keeps the object's orientation "
        "(a number is refused with 422)",
    )

    @field_validator("theta", mode="before")
    @classmethod
    def _no_theta(cls, v: Any) -> None:
        if v is not None:
            raise ValueError(PUSH_THETA_REFUSED)
        return None


class PushJobSpec(BaseModel):
    model_config = STRICT
    kind: Literal["push"] = "push"
    object_id: str = Field(min_length=1, max_length=NAME_MAX)
    target: PushTarget | None = Field(default=None, description="target position of the object")
    waypoints_W: list[Point2] | None = Field(
        default=None, max_length=WAYPOINTS_MAX, description="world waypoints, m"
    )


class AssembleJobSpec(BaseModel):
    """The meso-scale peg-in-slot task; SI units (the seed's 2060.4 µm is 2.0604e-3 m)."""

    model_config = STRICT
    kind: Literal["assemble"] = "assemble"
    start: Pose2D = Pose2D(x=2.0604e-3, y=92e-6, theta=0.0872664626)
    tol_position_m: float = Field(default=76e-6, gt=0.0, le=0.01)
    tol_theta_rad: float = Field(default=0.0872664626, gt=0.0, le=math.pi)


JobSpec = Annotated[PickJobSpec | PushJobSpec | AssembleJobSpec, Field(discriminator="kind")]


class JobRequest(BaseModel):
    """Body of POST /jobs."""

    model_config = STRICT
    cell: str = Field(default="cell0", pattern=r"^[A-Za-z0-9_\-]{1,32}$")
    approval: ApprovalPolicy = "operator"
    spec: JobSpec


class JobEvent(BaseModel):
    """One event of a job's log (REST, SSE and the recording's ``/job/events``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    seq: int = Field(ge=1, description="1, 2, ... per job")
    ts: float = Field(description="Unix time, s")
    state: JobState
    message: str
    data: dict[str, Any] = Field(
        description="e.g. the operator's name and action of a decision, a result"
    )


# ---------------------------------------------------------------------------------------------
# The cell contract (DESIGN.md): what any driver, simulated or real, serves
# ---------------------------------------------------------------------------------------------

ClockMode = Literal["lockstep", "realtime"]


class CameraInfo(BaseModel):
    model_config = STRICT
    name: str
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    K: list[list[float]] = Field(description="3x3 intrinsics, OpenCV convention, pixels")
    encodings: list[str] = Field(description="e.g. ['rgb8', 'depth_m_f32']")
    rate_hz: float = Field(gt=0.0, description="frame rate tracking is published at")
    X_WC: Pose3D | None = Field(
        default=None, description="nominal camera pose (frames carry the actual one)"
    )


class CellLimits(BaseModel):
    model_config = STRICT
    workspace_min_W: Vec2 = Field(description="pusher workspace, lower corner (x, y), m")
    workspace_max_W: Vec2
    max_pusher_speed_m_s: float = Field(gt=0.0)
    max_gripper_width_m: float = Field(gt=0.0)
    max_grip_force_n: float = Field(gt=0.0)


class CellInfo(Msg):
    """Answer of ``cell/info``: read before the first command; valid while disconnected."""

    cell: str
    driver: str
    driver_version: str
    clock: ClockMode
    period_s: float = Field(gt=0.0)
    watchdog_periods: int = Field(ge=1)
    frames: list[str] = Field(description="frame names the cell reports in, e.g. ['W', 'C']")
    limits: CellLimits
    cameras: list[CameraInfo]
    capabilities: list[str] = Field(description="e.g. ['push', 'grasp', 'rgbd', 'tactile']")


# velocity: planar pusher velocity; place: pusher tip to a start point (from above, then down);
# retract: lift the pusher off; hold: zero velocity (advances a lockstep tick); grasp: approach and
# close around a fruit; gripper: one period of the grasp force loop (force + motion); release:
# open and end the grasp (placed or dropped, in ``applied``).
CommandKind = Literal["velocity", "place", "retract", "hold", "grasp", "gripper", "release"]


class CellCommand(Msg):
    """One command on ``cell/cmd``. The cell ignores a repeated ``cmd_id`` and one received
    after ``valid_until_s`` (cell clock). In lockstep every accepted command advances one tick."""

    cmd_id: str = Field(min_length=1, max_length=128)
    valid_until_s: float = Field(description="cell clock time after which the command is void")
    kind: CommandKind
    source: str = Field(default="", description="sender, e.g. 'control/<id>'")
    job_id: str = ""
    v_WP: Vec2 | None = Field(
        default=None, description="planar pusher tip velocity in W, m/s (velocity)"
    )
    p_WP: Vec2 | None = Field(default=None, description="pusher tip start point in W, m (place)")
    width_m: float | None = Field(default=None, ge=0.0, description="gripper opening (gripper)")
    force_n: float | None = Field(default=None, ge=0.0, description="grip force target (gripper)")
    lift_m: float | None = Field(
        default=None, description="gripper height above the table (gripper)"
    )
    X_WG: Pose3D | None = Field(default=None, description="grasp pose of the gripper G (grasp)")
    opening_m: float | None = Field(
        default=None, ge=0.0, description="finger opening for the approach (grasp)"
    )
    pre_distance_m: float | None = Field(
        default=None, ge=0.0, description="approach distance along z_G (grasp)"
    )
    p_WG: Vec3 | None = Field(
        default=None, description="gripper displacement from the grasp pose, m (gripper)"
    )
    v_WG: Vec3 | None = None
    a_WG: Vec3 | None = None
    phase: str = Field(
        default="", description="grasp phase: close, lift, transport, place (gripper)"
    )
    dt_s: float | None = Field(
        default=None,
        gt=0.0,
        description="lockstep: advance this much instead of one period (the 500 Hz grasp loop)",
    )
    sent_wall_s: float = Field(
        default=0.0,
        description="sender's wall clock: for latency, and a command sent before a stop is void",
    )


class AppliedCommand(BaseModel):
    """What the cell actually did with the last command (after clipping), and why."""

    model_config = STRICT
    cmd_id: str
    kind: CommandKind
    v_WP: Vec2 = Field(default_factory=lambda: [0.0, 0.0])
    clipped: bool = False
    ok: bool = Field(
        default=True,
        description="False when the command could not be carried out (reason says why)",
    )
    reason: str = ""
    details: dict[str, Any] = Field(
        default_factory=dict, description="e.g. what a release measured"
    )
    received_wall_s: float = 0.0
    sent_wall_s: float = 0.0


class CellState(Msg):
    """``cell/state`` (latest wins). Consumers treat a state older than a few periods as a fault."""

    cell: str
    seq: int = Field(ge=0)
    t_s: float = Field(description="cell clock, s")
    stamp_wall_s: float
    clock: ClockMode
    applied: AppliedCommand | None = None
    p_WP: Vec3 = Field(description="pusher tip position in W, m")
    v_WP: Vec2 = Field(description="pusher tip velocity being executed, m/s")
    contact: bool = Field(
        default=False, description="the pusher touches something (its force or contact sensor)"
    )
    gripper_width_m: float = 0.0
    gripper_force_n: float = 0.0
    gripper_z_m: float = 0.0
    tactile: list[float] = Field(
        default_factory=list,
        description="per finger (left, right): f_n, f_t x, f_t y, τ_n (N, N·m)",
    )
    holding: str = Field(default="", description="what the gripper holds ('' when empty)")
    estopped: bool = False
    stopped_reason: str = Field(
        default="", description="why motion was last stopped (watchdog, e-stop…)"
    )
    faults: list[str] = Field(default_factory=list)


class FrameHeader(Msg):
    """Attachment of a ``cell/frame`` reply: the payload holds the arrays back to back."""

    cell: str
    camera: str
    stamp_s: float
    K: list[list[float]]
    X_WC: Pose3D
    arrays: list[ArrayHeader]


_ITEMSIZE = {"uint8": 1, "uint16": 2, "float32": 4, "float64": 8}


def split_arrays(payload: bytes, header: FrameHeader) -> dict[str, tuple[ArrayHeader, memoryview]]:
    """The raw little-endian bytes of each array of a frame reply, by encoding.

    Turning a view into an array (``np.frombuffer(view, "<f4").reshape(a.shape)``) is the
    consumer's business; this checks the layout (offsets and sizes inside the payload) so a bad
    reply fails here, with a clear error, and not in the consumer's reshape."""
    out: dict[str, tuple[ArrayHeader, memoryview]] = {}
    view = memoryview(payload)
    for a in header.arrays:
        n = _ITEMSIZE[a.dtype]
        for d in a.shape:
            n *= d
        if a.offset + n > len(payload):
            raise ValueError(
                f"array {a.encoding} ({n} bytes at {a.offset})"
                f" exceeds the {len(payload)}-byte payload"
            )
        out[a.encoding] = (a, view[a.offset : a.offset + n])
    return out


class EstopRequest(Msg):
    source: str = ""
    reason: str = ""


class EstopReleaseRequest(Msg):
    source: str = Field(min_length=1, description="who releases the latch (logged)")
    reason: str = ""
    subject: str = Field(
        default="",
        max_length=64,
        description="the releaser's bus user (the key's last chunk; the router's access "
        "control is what makes it true)",
    )


class EstopReply(Msg):
    cell: str
    latched: bool
    t_s: float
    v_WP: Vec2 = Field(description="pusher velocity after the request, m/s")
    released_by: str = Field(
        default="", max_length=64, description="a release: the subject the cell logged"
    )


# ---------------------------------------------------------------------------------------------
# Worker requests and replies
# ---------------------------------------------------------------------------------------------


class HealthMsg(Msg):
    cell: str
    role: str
    ident: str
    pid: int
    ok: bool
    status: str = Field(description="'idle', 'busy', 'degraded', 'estopped'…")
    uptime_s: float
    job_id: str = ""
    detail: dict[str, Any] = Field(default_factory=dict)


class EstimateRequest(Msg):
    job_id: str = ""


class TrackMsg(Msg):
    """Slider pose from the perception worker's tracker (``perception/track``), one per frame.

    ``stamp_s`` is the frame's capture time on the cell clock: the consumer measures the
    estimate's age against its own cell time (capture → command applied). ``lost`` is raised
    after a few frames without a fit; the pose is then the last good one and must not be used."""

    cell: str
    job_id: str = ""
    seq: int
    stamp_s: float = Field(description="capture time of the frame, cell clock, s")
    estimate_wall_s: float = Field(default=0.0, description="wall clock when it was computed")
    processing_s: float = Field(default=0.0, ge=0.0, description="tracker time on this frame")
    object_id: str
    pose: Pose2D | None = None
    quality: float = Field(default=0.0, ge=0.0, le=1.0, description="fraction of the top face seen")
    sigma_xy_m: float | None = Field(default=None, description="1-σ position uncertainty, m")
    sigma_theta_rad: float | None = Field(default=None, description="1-σ heading uncertainty")
    success: bool
    lost: bool = False
    reason: str = ""


class TrackRequest(Msg):
    """Start tracking one slider (``perception/track/start``): the id and pose a plan names."""

    job_id: str
    object_id: str
    pose: Pose2D = Field(description="where the plan expects it (the plan's start)")
    size_m: Vec3 | None = Field(default=None, description="box extents; None: from the scene")


class SimTruthMsg(Msg):
    """``sim/truth``: a simulator's true object poses and pusher (never from a robot cell)."""

    cell: str
    t_s: float = Field(description="cell clock, s")
    objects: dict[str, Pose2D]
    sizes_m: dict[str, Vec3] = Field(default_factory=dict)
    p_WP: Vec2 | None = None
    touching: str = Field(default="", description="id of the object the pusher pushes")


class PlanRequest(Msg):
    job_id: str
    spec: JobSpec
    scene: SceneEstimateMsg | None = None
    pushes_done: int = Field(default=0, ge=0)


class PlanReply(Msg):
    """Exactly one of ``pick``/``push``/``assembly`` when ``success``; else the reason."""

    job_id: str
    success: bool
    reason: str = ""
    pick: PickPlanMsg | None = None
    push: PushPlanMsg | None = None
    assembly: AssemblyPlanMsg | None = None


class ExecuteRequest(Msg):
    """Execute one plan: exactly one of ``push``/``grasp``/``assembly``."""

    job_id: str
    push: PushPlanMsg | None = None
    grasp: GraspPlanMsg | None = None
    assembly: AssemblyPlanMsg | None = None


class ExecuteAck(Msg):
    job_id: str
    accepted: bool
    reason: str = ""
    worker: str = Field(default="", description="liveliness id of the worker that runs it")


class StopRequest(Msg):
    job_id: str = Field(default="", description="empty: whatever runs")
    reason: str
