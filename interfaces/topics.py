"""zenoh key expressions, payload layouts, rates and units of the service, in one place.

Key expressions (``<vehicle>`` defaults to :data:`DEFAULT_VEHICLE`):

``hsv/<vehicle>/fc/telemetry``
    Flight controller, one sample per control step k (the state x_k it received and the command
    u_k it answered), batched: a payload is one or more records concatenated (at most
    :data:`TELEMETRY_BATCH_MAX` records, at most :data:`TELEMETRY_BATCH_PERIOD_S` of wall time old;
    :func:`unpack_batch`) (100 Hz by default, up to 1 kHz), binary
    little-endian record :data:`TELEMETRY_STRUCT` (:class:`TelemetrySample`), published with
    congestion control BLOCK so that a recorder sees every step.
``hsv/<vehicle>/fc/event``
    Flight controller, on occurrence: UTF-8 JSON object with ``"kind"`` (``"statustext"``,
    ``"command"``, ``"mode_switch"``, ``"supervisor_wait"``, ``"failsafe"``, ``"flight_end"`` with
    the controller's ``summary``, ...), ``step`` and ``t_s`` (the control step at or after which it
    happened) and fields named with units.
``hsv/<vehicle>/fc/config``
    Queryable of the flight controller: UTF-8 JSON with ``input_limits`` (``phi_min``,
    ``phi_max``, ``delta_e_min_rad``, ``delta_e_max_rad``), ``envelope`` (ft, ft/s),
    ``control_period_s``, ``method``, ``dwell_time_s`` (per mode) and ``switching`` (``rule``,
    ``tau_s`` the tau the rule applies per mode, ``persistence_period_s`` T, ``q_max`` Q,
    ``initial_dwell_satisfied``).
``hsv/<vehicle>/alive/<role>``
    Liveliness tokens (``fc``, ``bridge``): a killed process disappears within milliseconds,
    a hung one after one lease.
Sessions use explicit TCP endpoints and multicast scouting off (SERVICE.md: zenoh 1.x peers do
not relay for other peers; multicast does not cross docker networks). Two topologies: without a
router the flight controller's peer session listens and the bridge's peer session connects to it;
with a router (compose) both are *clients* of the router (measured here: two peers attached to a
router without listen endpoints of their own never see each other's publications or tokens).
Across hosts every session takes mutual TLS and user/password credentials from ``HSV_ZENOH_*`` files
(:mod:`interfaces.zenoh_auth`, :func:`zenoh_config_entries`).
"""

from __future__ import annotations

import json
import math
import struct
from typing import Final, Literal, NamedTuple

from interfaces.config_checks import check_choice
from interfaces.state import N_STATES
from interfaces.zenoh_auth import ZenohCredentials, check_endpoints

DEFAULT_VEHICLE: Final[str] = "hsv1"
DEFAULT_ZENOH_PORT: Final[int] = 7447
"""zenoh's conventional port: the router in compose, the flight controller's listener otherwise."""
DEFAULT_PLANT_PORT: Final[int] = 4560
"""The plant's TCP listener for the flight controller (PX4's simulator port)."""
DEFAULT_GS_PORT: Final[int] = 5760
"""The flight controller's ground-station listener (ArduPilot SITL's MAVLink port)."""
DEFAULT_VIEWER_GRPC_PORT: Final[int] = 9876
"""The rerun viewer's gRPC port (the recording stream the web page loads)."""
DEFAULT_VIEWER_WEB_PORT: Final[int] = 9090
"""The rerun web viewer's HTTP port."""
LOCAL_ZENOH_ENDPOINT: Final[str] = f"tcp/127.0.0.1:{DEFAULT_ZENOH_PORT}"
"""The zenoh endpoint on this machine a controller listens on, a router serves and a bridge connects to by default."""
ZENOH_MODES: Final[tuple[str, ...]] = ("peer", "client", "router")
"""The modes of a zenoh session (:func:`zenoh_config_entries`)."""


def telemetry_key(vehicle: str = DEFAULT_VEHICLE) -> str:
    """Key expression of the per-control-step telemetry."""
    return f"hsv/{vehicle}/fc/telemetry"


def event_key(vehicle: str = DEFAULT_VEHICLE) -> str:
    """Key expression of the controller's events (JSON)."""
    return f"hsv/{vehicle}/fc/event"


def config_key(vehicle: str = DEFAULT_VEHICLE) -> str:
    """Key expression of the controller's configuration queryable (JSON)."""
    return f"hsv/{vehicle}/fc/config"


def liveliness_key(role: str, vehicle: str = DEFAULT_VEHICLE) -> str:
    """Key expression of a process's liveliness token (``role`` is ``fc`` or ``bridge``)."""
    return f"hsv/{vehicle}/alive/{role}"


class TelemetrySample(NamedTuple):
    """One control step as the flight controller saw and answered it (simulated time).

    A named tuple: built and packed once per control step in the controller's loop (a frozen
    dataclass costs about 60 us per sample there).

    Units are in the names; state order of :mod:`interfaces.state` (paper eq. 1). ``mode``
    and ``mode_proposed`` are 1-based mode indices sigma; ``reference_*`` is the prefiltered
    reference the law tracks, ``commanded_*`` the operator's target; ``weights`` are the six Bernstein
    tensor-product weights lambda_k (k = 2 i_V + j_H); ``lyapunov`` is V_sigma(x_cl).

    The dwell-time gate (:class:`flight_controller.supervisor.Supervisor`): ``dwell_elapsed_s`` is
    the time in the active mode, ``dwell_required_s`` its tau; ``t_portion_switches`` and
    ``t_portion_elapsed_s`` are the switches and the closed intervals' length of the open T-portion
    (0 when none is open); ``switch_allowed`` is 1 when leaving the active mode at this step would
    keep the switching record admissible. ``cycle_us`` is the wall time from the previous plant
    state's arrival at the controller to this one's (0 for the first): in lockstep the round trip
    through the plant, in real time the control period plus the arrival jitter.

    The ``truth_*`` fields are the simulator's disturbances as the plant reports them with the state
    (``HSV_VEHICLE_STATE`` extensions), kept for the record and never read by the law: w1 on H' and
    w2 on V' at ``t_s`` (paper eq. 1), and the gust (turbulence plus injection) held over the control
    period that ended at this state.
    """

    t_s: float
    step: int
    altitude_ft: float
    velocity_ftps: float
    alpha_rad: float
    theta_rad: float
    pitch_rate_radps: float
    eta1: float
    eta1_dot_per_s: float
    eta2: float
    eta2_dot_per_s: float
    phi: float
    delta_e_rad: float
    reference_altitude_ft: float
    reference_velocity_ftps: float
    commanded_altitude_ft: float
    commanded_velocity_ftps: float
    lyapunov: float
    dwell_elapsed_s: float
    dwell_required_s: float
    w0: float
    w1: float
    w2: float
    w3: float
    w4: float
    w5: float
    compute_us: float
    mode: int
    mode_proposed: int
    waiting: int
    flags: int
    switches: int
    deadline_misses: int
    injection: int = 0
    """Kinds of :mod:`interfaces.injection` acting at this step (bits: 1 gust, 2 kick, 4 actuator, 8 link drop)."""
    cycle_us: float = 0.0
    t_portion_elapsed_s: float = 0.0
    t_portion_switches: int = 0
    switch_allowed: int = 0
    truth_w1_ftps: float = 0.0
    truth_w2_ftps2: float = 0.0
    truth_gust_u_ftps: float = 0.0
    truth_gust_alpha_rad: float = 0.0

    def pack(self) -> bytes:
        """The binary payload (:data:`TELEMETRY_STRUCT`)."""
        return TELEMETRY_STRUCT.pack(*self)

    @classmethod
    def unpack(cls, payload: bytes) -> TelemetrySample:
        """Decode a payload; raises ``ValueError`` on a wrong size."""
        if len(payload) != TELEMETRY_STRUCT.size:
            raise ValueError(f"telemetry payload has {len(payload)} bytes, expected {TELEMETRY_STRUCT.size}")
        return cls(*TELEMETRY_STRUCT.unpack(payload))

    def is_finite(self) -> bool:
        """True when every float field is finite."""
        return all(math.isfinite(v) for v in self if isinstance(v, float))


TELEMETRY_STRUCT: Final[struct.Struct] = struct.Struct(
    "<dI" + "d" * N_STATES + "dd" + "ddddd" + "ff" + "f" * 6 + "f" + "BBBB" + "II" + "B" + "ffIB" + "ffff"
)
"""Little-endian layout: t_s f64, step u32, 9 states f64, phi f64, delta_e f64, 4 references and
the Lyapunov value f64, dwell elapsed/required f32, 6 weights f32, compute time f32 (us),
mode u8, proposed mode u8, waiting u8, flags u8 (:data:`FLAG_SATURATED_PHI`, ...), switches u32,
deadline misses u32, injection u8, cycle time f32 (us), the open T-portion's closed length f32 (s)
and switches u32, switch allowed u8, the four ``truth_*`` disturbances f32."""

WALL_CLOCK_FIELDS: Final[tuple[str, ...]] = ("compute_us", "cycle_us")
"""Fields measured on the wall clock: they differ between two otherwise identical lockstep flights."""

TELEMETRY_FIELDS: Final[tuple[str, ...]] = TelemetrySample._fields

TELEMETRY_BATCH_MAX: Final[int] = 20
"""Most records in one telemetry payload (per-message costs dominate at 1 kHz and in lockstep)."""
TELEMETRY_BATCH_PERIOD_S: Final[float] = 0.02
"""A telemetry batch is published at the latest this long (wall clock) after its first record."""


def unpack_batch(payload: bytes) -> list[TelemetrySample]:
    """Decode a telemetry payload of one or more records; ``ValueError`` when its size is not a multiple."""
    size = TELEMETRY_STRUCT.size
    if not payload or len(payload) % size:
        raise ValueError(f"telemetry payload has {len(payload)} bytes, not a multiple of {size}")
    return [TelemetrySample(*rec) for rec in TELEMETRY_STRUCT.iter_unpack(payload)]


FLAG_SATURATED_PHI: Final[int] = 1
"""``flags`` bit: the controller clipped phi to its limits."""
FLAG_SATURATED_DELTA_E: Final[int] = 2
"""``flags`` bit: the controller clipped delta_e to its limits."""
FLAG_INTEGRATOR_FROZEN: Final[int] = 4
"""``flags`` bit: anti-windup skipped the integrator update this step."""


def encode_event(kind: str, **values: object) -> bytes:
    """A JSON event payload for :func:`event_key`."""
    return json.dumps({"kind": kind, **values}, sort_keys=True).encode()


def zenoh_config_entries(
    *, mode: str = "peer", listen: tuple[str, ...] = (), connect: tuple[str, ...] = (),
    credentials: ZenohCredentials | Literal["env"] | None = "env",
) -> dict[str, str]:
    """JSON5 entries (path -> value) of a zenoh session config: explicit endpoints, no multicast, credentials.

    Every zenoh session of the service is configured here (the router, the controller, the relay, the
    bridge), so that the ``HSV_ZENOH_*`` credentials (:mod:`interfaces.zenoh_auth`) apply to all of them.

    Parameters
    ----------
    mode : str
        ``"peer"``, ``"client"`` or ``"router"``.
    listen, connect : tuple of str
        Endpoints such as ``"tcp/127.0.0.1:7447"`` (``"tls/HOST:7447"`` with credentials).
    credentials : ZenohCredentials, "env" or None
        Mutual TLS and user/password of the session; ``"env"`` (the default) reads and checks them from the
        ``HSV_ZENOH_*`` variables (:meth:`ZenohCredentials.from_env`), None opens it without any.

    Raises
    ------
    ZenohCredentialError
        A credential file cannot be used, or an endpoint does not match (plain with credentials, ``tls/`` without).
    """
    check_choice("zenoh mode", mode, ZENOH_MODES)
    creds = ZenohCredentials.from_env() if credentials == "env" else credentials
    check_endpoints(creds, (*listen, *connect))
    return {
        "mode": json.dumps(mode),
        "listen/endpoints": json.dumps(list(listen)),
        "connect/endpoints": json.dumps(list(connect)),
        "scouting/multicast/enabled": "false",
        **(creds.config_entries() if creds is not None else {}),
    }


def split_endpoints(text: str) -> tuple[str, ...]:
    """Parse a comma-separated endpoint list (flag or environment variable)."""
    return tuple(e.strip() for e in text.split(",") if e.strip())
