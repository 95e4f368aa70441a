"""The threat planner: choose an escape direction from times to contact and bearings.

Where the study's balance planner (``baseline``) only compares the flow in two halves of the
image, this planner reasons on :class:`~flowavoid.types.Threat` values (bearing, elevation,
time to contact, corridor membership, confidence):

1. **Urgency** of each threat: ``confidence * max(0, 1 - ttc / ttc_horizon_s)``; a threat in the
   flight corridor whose time to contact is unknown counts ``confidence * unknown_ttc_urgency``,
   or ``confidence * close_urgency`` when it is ``close`` (large in the view: close, never
   clear).  The frame-wide looming (a wall filling the view) is one more threat in the corridor
   until a tracked looming obstacle takes its place.
2. **Cost per direction** (forward, left, right, up, down): the sum of the urgencies, each
   weighted by its angular proximity to that direction, ``exp(-d^2 / 2 sigma^2)`` with ``d``
   the angle from the threat's edge to the direction.  Threats flagged ``in_corridor`` weigh
   fully on the forward direction.
3. **Decision.**  Brake when a threat in the corridor is closer than ``brake_ttc_s`` or every
   escape costs at least ``blocked_cost``; go forward (yawing toward ``goal_bearing_deg``) when
   the forward cost is below ``clear_cost``; otherwise escape in the cheapest direction.
   **Near field:** when confirmed obstacles cover ``occupied_frac`` of the corridor or more, the
   drone never goes forward: it escapes sideways with no forward speed where a way is free, and
   brakes otherwise; and no forward speed target exceeds ``caution_speed_mps`` while a threat
   in the corridor is closer than ``caution_ttc_s``, or the frame-wide looming's time to contact
   is (from ``looming_caution_confidence``, below the confidence it needs to be a threat), and
   for ``caution_hold_s`` after.
4. **Hysteresis.**  An escape is kept for at least ``min_hold_s`` and until another direction is
   cheaper by ``switch_margin`` (or the current one becomes blocked, which switches at once), so
   noise around a threat dead ahead does not flip the drone between left and right.
5. **Smoothing and rate limits** on the continuous command, from the frames' timestamps: a
   first-order low-pass (``smoothing_tau_s``), then per-axis limits: speeding up by at most
   ``max_accel_mps2 * dt``, slowing down by at most ``max_decel_mps2 * dt``, yaw rate by at most
   ``max_yaw_accel_dps2 * dt``.  ``BRAKE`` skips the low-pass (it decelerates as hard as
   allowed); vehicles that honour the label (the Tello) stop at once.
6. **Untrusted perception** (``ego.valid`` False): every speed target is scaled by
   ``untrusted_speed_factor``.  The safety supervisor adds its own, stricter rules.

Output: body-frame velocities (m/s, lateral positive right, vertical positive up), yaw rate
(deg/s, positive right), the discrete label and a reason with the numbers behind it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal

from pydantic import Field, model_validator

from flowavoid.avoidance.base import PLANNERS, Planner, PlannerInput
from flowavoid.avoidance.nearfield import NearFieldMemory, NearFieldSettings, Sighting
from flowavoid.settings import Settings, tunable
from flowavoid.types import CameraModel, Command, CommandLabel, Looming, Nearness, Threat, fuse_velocity

__all__ = ["ThreatPlanner", "threat_urgency", "direction_costs", "ESCAPES", "rate_limit", "looming_threat", "looming_threats",
           "view_limited_lateral"]

#: Escape directions and their labels.
ESCAPES: dict[str, CommandLabel] = {
    "left": CommandLabel.LEFT, "right": CommandLabel.RIGHT, "up": CommandLabel.UP, "down": CommandLabel.DOWN,
}
#: Frame interval assumed for the first command and after a gap (seconds).
DEFAULT_DT_S = 1.0 / 30.0


def threat_urgency(threat: Threat, *, ttc_horizon_s: float, unknown_ttc_urgency: float,
                   close_urgency: float | None = None) -> float:
    """How pressing one threat is, in ``[0, 1]``.

    ``confidence * max(0, 1 - ttc / ttc_horizon_s)`` for a finite time to contact; for an
    unknown (infinite) one, ``confidence * unknown_ttc_urgency`` when the threat is in the
    corridor and 0 otherwise, or ``confidence * close_urgency`` (when given) for a ``close``
    threat (large in the view with no expansion to time: close, never clear).
    """
    confidence = min(1.0, max(0.0, float(threat.confidence)))
    ttc = float(threat.ttc_s)
    if math.isfinite(ttc):
        return confidence * max(0.0, 1.0 - max(0.0, ttc) / ttc_horizon_s)
    if not threat.in_corridor:
        return 0.0
    if threat.close and close_urgency is not None:
        return confidence * max(close_urgency, unknown_ttc_urgency)
    return confidence * unknown_ttc_urgency


def _proximity(threat: Threat, bearing_deg: float, elevation_deg: float, sigma_deg: float) -> float:
    """``exp(-d^2 / 2 sigma^2)``; ``d`` is the angle from the threat's edge to the direction (>= 0)."""
    d = math.hypot(threat.bearing_deg - bearing_deg, threat.elevation_deg - elevation_deg)
    d = max(0.0, d - 0.5 * max(0.0, float(threat.size_deg)))
    return math.exp(-0.5 * (d / sigma_deg) ** 2)


def direction_costs(threats: Iterable[Threat], directions: Mapping[str, tuple[float, float]], *,
                    sigma_deg: float, ttc_horizon_s: float, unknown_ttc_urgency: float,
                    corridor_direction: str | None = "forward", close_urgency: float | None = None,
                    unknown_ttc_combine: str = "sum") -> dict[str, float]:
    """The cost of each direction: urgencies weighted by angular proximity, summed over threats.

    With ``unknown_ttc_combine="max"`` the threats whose time to contact is unknown add only
    their largest weighted urgency to a direction (threats with a time to contact still add up):
    several boxes of unknown distance in one direction say "something is there" once, not n
    times closer.  How fragmented a detector's view is (a hand in three boxes, the blobs a
    compressed stream leaves) must not multiply the cost; how much of the corridor they cover is
    the occupancy rule's business.

    >>> from flowavoid.types import Threat
    >>> blob = Threat(bearing_deg=0.0, elevation_deg=0.0, ttc_s=float("inf"), in_corridor=True,
    ...               confidence=1.0, source="track", track_id=1, box=(0, 0, 1, 1), size_deg=2.0)
    >>> kw = dict(sigma_deg=15.0, ttc_horizon_s=4.0, unknown_ttc_urgency=0.15)
    >>> round(direction_costs([blob] * 4, {"forward": (0.0, 0.0)}, **kw)["forward"], 2)
    0.6
    >>> round(direction_costs([blob] * 4, {"forward": (0.0, 0.0)}, unknown_ttc_combine="max", **kw)["forward"], 2)
    0.15

    Parameters
    ----------
    threats:
        The frame's threats.
    directions:
        ``{name: (bearing_deg, elevation_deg)}``, angles from the optical axis (bearing positive
        right, elevation positive up).
    sigma_deg:
        Angular width of the proximity weight.
    corridor_direction:
        The direction in which threats flagged ``in_corridor`` weigh fully (proximity 1).
    """
    if unknown_ttc_combine not in ("sum", "max"):
        raise ValueError(f"unknown_ttc_combine: expected 'sum' or 'max', got {unknown_ttc_combine!r}")
    threats = tuple(threats)
    costs = {}
    for name, (bearing, elevation) in directions.items():
        total, unknown = 0.0, 0.0
        for threat in threats:
            urgency = threat_urgency(threat, ttc_horizon_s=ttc_horizon_s, unknown_ttc_urgency=unknown_ttc_urgency,
                                     close_urgency=close_urgency)
            if urgency <= 0.0:
                continue
            weight = 1.0 if (name == corridor_direction and threat.in_corridor) else _proximity(
                threat, bearing, elevation, sigma_deg)
            if unknown_ttc_combine == "max" and not math.isfinite(float(threat.ttc_s)):
                unknown = max(unknown, urgency * weight)
            else:
                total += urgency * weight
        costs[name] = total + unknown
    return costs


def rate_limit(previous: float, target: float, dt_s: float, *, accel: float, decel: float) -> float:
    """``target`` moved no further from ``previous`` than the rate limits allow in ``dt_s``.

    Speeding up (the magnitude grows, same sign) is limited to ``accel * dt_s``; slowing down or
    reversing through zero to ``decel * dt_s``.
    """
    delta = target - previous
    speeding_up = abs(target) > abs(previous) and (previous == 0.0 or math.copysign(1.0, target) == math.copysign(1.0, previous))
    limit = (accel if speeding_up else decel) * dt_s
    return previous + max(-limit, min(limit, delta))


def looming_threats(looming: Looming | None, camera: CameraModel, *, min_confidence: float,
                    declared: bool = True) -> tuple[Threat, ...]:
    """:func:`looming_threat`, one threat per looming column run (a wall with a gap: one each side)."""
    whole = looming_threat(looming, camera, min_confidence=min_confidence, declared=declared)
    if whole is None or looming is None or len(looming.columns) < 2:
        return () if whole is None else (whole,)
    x0, y0, x1, y1 = whole.box
    out = []
    for c0, c1 in looming.columns:
        left, right = float(camera.bearing_deg(c0)), float(camera.bearing_deg(c1))
        out.append(Threat(bearing_deg=(left + right) / 2.0, elevation_deg=whole.elevation_deg, ttc_s=whole.ttc_s,
                          in_corridor=whole.in_corridor and _overlaps_corridor(left, right), confidence=whole.confidence,
                          source="looming", track_id=-1, box=(float(c0), y0, float(c1), y1), size_deg=right - left))
    return tuple(out)


def view_limited_lateral(forward: float, lateral: float, camera: CameraModel, *, margin_deg: float,
                         blind_mps: float) -> tuple[float, str]:
    """The sideways speed capped so that the direction of travel stays ``margin_deg`` inside the
    camera's horizontal field of view, plus ``blind_mps``: ``(lateral, why)``, ``why`` empty
    when nothing was capped (and always with ``margin_deg`` 90: no cap).

    >>> view_limited_lateral(0.0, 0.5, CameraModel(320, 240, 90.0), margin_deg=15.0, blind_mps=0.1)[0]
    0.1
    >>> round(view_limited_lateral(1.0, 0.9, CameraModel(320, 240, 90.0), margin_deg=15.0, blind_mps=0.1)[0], 3)
    0.677
    """
    if margin_deg >= 90.0:
        return lateral, ""
    half = max(0.0, camera.hfov_deg / 2.0 - margin_deg)
    cap = max(0.0, forward) * math.tan(math.radians(half)) + blind_mps
    if abs(lateral) <= cap:
        return lateral, ""
    return math.copysign(cap, lateral), (f"sideways {abs(lateral):.2f} -> {cap:.2f} m/s: the direction of travel "
                                         f"stays {margin_deg:.0f} deg inside the view")


def _iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]) + 1.0)
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]) + 1.0)
    inter = iw * ih
    union = (a[2] - a[0] + 1.0) * (a[3] - a[1] + 1.0) + (b[2] - b[0] + 1.0) * (b[3] - b[1] + 1.0) - inter
    return inter / union if union > 0 else 0.0


def _overlaps_corridor(left_deg: float, right_deg: float, half_width_deg: float = 18.0) -> bool:
    return left_deg <= half_width_deg and right_deg >= -half_width_deg


def looming_threat(looming: Looming | None, camera: CameraModel, *, min_confidence: float,
                   declared: bool = True) -> Threat | None:
    """The frame-wide looming as a threat in the corridor (None unless short, timed and confident;
    with ``declared`` False also one the estimator did not declare: unconfirmed, or beside its FOE)."""
    if (looming is None or not looming.valid or (declared and not looming.source) or looming.region is None
            or not math.isfinite(looming.ttc_s) or looming.confidence < min_confidence):
        return None
    x0, y0, x1, y1 = looming.region
    bearing = float(camera.bearing_deg((x0 + x1) / 2.0))
    elevation = float(camera.elevation_deg((y0 + y1) / 2.0))
    size = float(camera.bearing_deg(x1)) - float(camera.bearing_deg(x0))
    return Threat(bearing_deg=bearing, elevation_deg=elevation, ttc_s=float(looming.ttc_s), in_corridor=True,
                  confidence=float(looming.confidence), source="looming", track_id=-1, box=(x0, y0, x1, y1),
                  size_deg=size)


@dataclass(frozen=True)
class _Target:
    forward: float
    lateral: float
    vertical: float
    yaw: float
    label: CommandLabel
    reason: str
    forward_ceiling: float = math.inf  # applied after the rate limits: slowing near an obstacle is never delayed


@dataclass(frozen=True)
class _Slide:
    side: int  # +1 right, -1 left
    x0: float  # where this leg began, in the near-field memory's frame
    y0: float
    yaw0: float
    leg_m: float
    held_s: float  # the last time the way ahead was held


@PLANNERS.register("threat", aliases=("default",))
class ThreatPlanner(Planner):
    """Escape among left / right / up / down / brake by time to contact and bearing (module docstring)."""

    summary = "escape direction from threats' time to contact and bearing, with hysteresis and rate limits"

    class Settings(Settings):
        cruise_speed_mps: float = Field(1.0, ge=0, le=10, description="forward speed when the corridor is clear")
        escape_forward_speed_mps: float = tunable(0.5, low=0.2, high=0.8, ge=0, le=10, description="forward speed while escaping with the way ahead clear; it falls to 0 as the forward cost reaches blocked_cost")
        escape_lateral_speed_mps: float = Field(0.5, ge=0, le=10, description="sideways speed of a left/right escape")
        escape_vertical_speed_mps: float = Field(0.4, ge=0, le=10, description="climb/descent speed of an up/down escape")
        escape_yaw_rate_dps: float = tunable(15.0, low=5.0, high=30.0, ge=0, le=360, description="yaw rate toward a left/right escape")
        goal_yaw_gain_dps_per_deg: float = Field(1.0, ge=0, le=20, description="yaw rate per degree of goal bearing when clear")
        max_goal_yaw_rate_dps: float = Field(30.0, ge=0, le=360, description="largest yaw rate toward the goal")
        ttc_horizon_s: float = Field(4.0, gt=0, le=60, description="times to contact beyond this are not urgent")
        brake_ttc_s: float = tunable(0.8, low=0.4, high=1.5, ge=0, le=60, description="brake when a threat in the corridor is closer than this")
        unknown_ttc_urgency: float = Field(0.15, ge=0, le=1, description="urgency of a threat in the corridor with unknown time to contact (0.08 in the default preset: under clear_cost one such box alone no longer turns the drone; on simulator tuning seeds 6-11, levels 1-3, 108 episodes per profile: tello 6 -> 13 goals and 7 -> 4 collisions, ideal 71 -> 78 goals and 0 -> 2 collisions)")
        unknown_ttc_combine: Literal["sum", "max"] = Field("sum", description="threats with unknown time to contact add up per direction ('sum') or count once, the largest ('max'): 'max' keeps a drone moving through a fragmented view of noise blobs, but under the tello sensor profile it also flew into walls and trees (tuning seeds 0-1, 12 episodes: 4 collisions against 1 for 'sum', same progress), so 'sum' is the default")
        escape_angle_deg: float = Field(25.0, gt=0, le=90, description="angle from the optical axis at which each escape direction is evaluated")
        proximity_sigma_deg: float = Field(15.0, gt=0, le=90, description="angular width of a threat's influence on a direction")
        clear_cost: float = tunable(0.1, low=0.05, high=0.3, ge=0, description="forward cost below which the corridor is clear")
        blocked_cost: float = tunable(0.6, low=0.4, high=0.9, gt=0, description="an escape costing at least this is blocked; all blocked: brake")
        switch_margin: float = Field(0.2, ge=0, description="another escape must be cheaper by this to replace the current one")
        min_hold_s: float = tunable(0.6, low=0.2, high=1.5, ge=0, le=10, description="an escape is kept at least this long (unless it becomes blocked)")
        vertical_escapes: bool = Field(True, description="consider up and down as escapes")
        vertical_penalty: float = Field(0.05, ge=0, description="cost added to up/down so that lateral escapes win ties")
        min_escape_height_m: float = Field(0.5, ge=0, description="no down escape below this height (when telemetry knows it)")
        smoothing_tau_s: float = Field(0.15, ge=0, le=5, description="time constant of the command low-pass (0: none)")
        max_accel_mps2: float = Field(1.0, gt=0, le=50, description="largest increase of each speed per second")
        max_decel_mps2: float = Field(3.0, gt=0, le=50, description="largest decrease of each speed per second")
        max_yaw_accel_dps2: float = Field(120.0, gt=0, le=5000, description="largest change of the yaw rate per second")
        max_dt_s: float = Field(0.5, gt=0, le=10, description="a longer gap between frames restarts the smoothing from hover")
        untrusted_speed_factor: float = Field(0.5, ge=0, le=1, description="speed scale when ego-motion is invalid")
        close_urgency: float = Field(0.7, ge=0, le=1, description="urgency of a close threat (large in the view, unknown time to contact)")
        occupied_frac: float = Field(0.3, gt=0, le=1, description="obstacles covering this fraction of the corridor or more: never forward (escape with no forward speed, or brake)")
        caution_ttc_s: float = Field(2.0, ge=0, le=60, description="while a threat in the corridor is closer than this ...")
        caution_speed_mps: float = Field(0.2, ge=0, le=10, description="... no forward speed target exceeds this")
        looming_caution_confidence: float = Field(1.0, ge=0, le=1, description="the frame-wide looming's time to contact alone also calls for caution, from this confidence (1: off; only as a threat, from looming_min_confidence). On the straight tuning course (seeds 0-1, 6 scenarios, tello) its TTC < 2 s at confidence >= 0.2 held back 4 % of the frames with nothing within 2.8 m ahead and 43 % of those with something within 1.4 m, where it never counted as a threat; but in closed loop (tuning seeds 6-9, levels 1-3, tello, texture gate on, 72 episodes) 0.2 with a 0.3 s hold reached 6 goals against 13 and collided 11 times against 8, so it is off")
        caution_keep_ttc: bool = Field(False, description="under caution the forward speed is also capped at the current one x ttc / caution_ttc_s: the approach slows as the time to contact shrinks, where the fixed caution speed still closes on a surface. Off: on the tuning episodes above (texture gate on) 9 goals and 10 collisions against 13 and 8")
        caution_hold_s: float = Field(0.0, ge=0, le=10, description="a caution lasts this long after the last frame that called for it (0: only while called for)")
        looming_min_confidence: float = Field(0.6, ge=0, le=1, description="the frame-wide looming counts as a threat from this confidence")
        memory_looming_confidence: float = Field(0.6, ge=0, le=1, description="the near-field memory takes the frame-wide looming from this confidence, declared or not (from looming_min_confidence: only the declared one, the threat) ... (0.2 in the default preset: under the tello profile a wall 0.1-0.35 m ahead read 0.6-2.4 s at confidence 0.2-0.6, never declared, and the drone flew into it)")
        memory_looming_max_m: float = Field(0.6, gt=0, le=50, description="... an undeclared one only within this distance (time to contact x own forward speed)")
        memory_looming_frames: int = Field(1, ge=1, le=30, description="... and only once it has read near for this many frames in a row (under the tello profile a hovering drone's noise looms near now and then, one frame at a time). 1: with 2 and the memory's probe (near_field.probe_after_s 2, confirm_factor 2), tuning seeds 6-9 (72 episodes, tello) reached 13 goals against 9 but collided 4 times against 2")
        memory_looming_max_ttc_s: float = Field(math.inf, gt=0, description="... and only with a time to contact up to this (inf: near_field.max_ttc_s alone). At a creeping speed the looming of a distant scene under a compressed stream reads 2-3 s, which times the speed puts a phantom within memory_looming_max_m. inf: 2.5 with the memory's probe (near_field.probe_after_s 2, confirm_factor 2) reached 10 goals against 9 on tuning seeds 6-9 (72 episodes, tello) and collided 3 times against 2")
        view_margin_deg: float = Field(90.0, ge=0, le=90, description="the direction of travel stays this far inside the camera's horizontal field of view: the sideways speed is capped at forward speed x tan(half the field of view - this) + blind_lateral_mps (90: no cap). A forward camera does not see a sideways slide; but 10 deg cost more than it saved on the tuning episodes above (texture gate on: 9 goals and 10 collisions against 13 and 8; slower sidesteps met the crossing people)")
        blind_lateral_mps: float = Field(0.1, ge=0, le=10, description="... the sideways speed allowed beyond what the camera sees (a drone blocked ahead still sidesteps, slowly)")
        nearness_max_m: float = Field(1.0, ge=0, le=50, description="with the pipeline's nearness on: a run of columns whose parallax puts something nearer than this (distance / own speed x the speed) goes to the near-field memory, so that the drone does not sidestep into a trunk at the edge of the view, nor after it has left the view (0: none)")
        nearness_min_width_deg: float = Field(5.0, ge=0, le=180, description="... a narrower run does not")
        nearness_skip_moving: bool = Field(False, description="... leaving out the bins inside a moving object's box (its parallax is its own motion, not its distance: on validation seeds under ideal sensors most false near runs that last two frames)")
        nearness_frames: int = Field(2, ge=1, le=10, description="... and a run counts once near runs have overlapped it this many frames in a row (under the tello profile, tuning seeds 6-10, one episode per scenario: a run within 0.8 m with nothing within 1.5 m all round on 1.7 % of the frames alone, on 0.1 % two frames in a row; of the 46 frames with a surface within 0.6 m in view, 28 had a run over it, 25 two frames in a row)")
        memory_slide: bool = Field(False, description="when the near-field memory holds the way ahead (the corridor clear, a remembered obstacle within reach), slide along it (toward the goal's side, see slide_goal_deg), and back the other way after slide_leg_m, each leg twice the last: without it a drone in front of a wall it no longer sees loom hovers there until the episode ends. Off: on the tuning episodes (seeds 6-9, 6 scenarios, levels 1-3, 72 episodes) it reached more goals (ideal 49 -> 53, tello 5 -> 6) but collided more (ideal 0 -> 2, tello 2 -> 4: climbing and sidestepping blind next to the trees it had slid to)")
        slide_below_mps: float = Field(0.15, ge=0, le=10, description="the way ahead is held when the memory allows a cruise-speed forward command less than this")
        slide_lateral_mps: float = Field(0.3, gt=0, le=10, description="sideways speed of a slide")
        slide_leg_m: float = Field(2.5, gt=0, le=100, description="a slide turns back after this far, each later leg twice as long")
        slide_yaw_deg: float = Field(30.0, ge=0, le=90, description="a slide also yaws toward its side (at escape_yaw_rate_dps), up to this far from the heading it began at, so the camera sees more of where it goes")
        slide_goal_deg: float = Field(10.0, ge=0, le=180, description="a slide goes toward the goal's side when the goal is at least this far off the axis, else toward the remembered obstacle's nearer end")
        slide_forget_s: float = Field(3.0, ge=0, le=60, description="a slide whose way ahead has been free this long is over (a new one chooses its side again)")
        near_field: NearFieldSettings = Field(default_factory=NearFieldSettings, description="memory of looming obstacles in a dead-reckoned frame (flowavoid.avoidance.nearfield)")

        @model_validator(mode="after")
        def _consistent(self) -> ThreatPlanner.Settings:
            if self.brake_ttc_s >= self.ttc_horizon_s:
                raise ValueError(f"expected brake_ttc_s < ttc_horizon_s, got {self.brake_ttc_s} >= {self.ttc_horizon_s}")
            if self.clear_cost >= self.blocked_cost:
                raise ValueError(f"expected clear_cost < blocked_cost, got {self.clear_cost} >= {self.blocked_cost}")
            return self

    settings: ThreatPlanner.Settings

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self.debug: dict[str, Any] = {}
        self.reset()

    def reset(self) -> None:
        self.memory = NearFieldMemory(self.settings.near_field)
        self._escape: str | None = None
        self._escape_since_s = -math.inf
        self._last_t: float | None = None
        self._velocity = (0.0, 0.0, 0.0, 0.0)  # forward, lateral, vertical, yaw (last output)
        self._caution = (-math.inf, math.inf, math.inf)  # caution holds until this time; its TTC; its speed cap
        self._slide: _Slide | None = None
        self._near_streak = 0  # frames in a row with an undeclared looming near (memory_looming_frames)
        self._near_runs: list[tuple[float, float, int]] = []  # last frame's near parallax runs and their streaks
        self.debug = {}

    @property
    def escape(self) -> str | None:
        """The escape being held (``"left"``, ``"right"``, ``"up"``, ``"down"``) or None."""
        return self._escape

    # ------------------------------------------------------------------------------------
    def _directions(self, inp: PlannerInput) -> dict[str, tuple[float, float]]:
        a = self.settings.escape_angle_deg
        dirs = {"left": (-a, 0.0), "right": (a, 0.0)}
        if self.settings.vertical_escapes:
            dirs["up"] = (0.0, a)
            height = inp.telemetry.height_m if inp.telemetry is not None else math.nan
            if not (math.isfinite(height) and height < self.settings.min_escape_height_m):
                dirs["down"] = (0.0, -a)
        return dirs

    def _threats(self, inp: PlannerInput, extra: tuple[Threat, ...]) -> tuple[Threat, ...]:
        """The frame's threats, plus the frame-wide looming (``extra``, from :func:`looming_threats`)
        until a tracked looming threat covers it.

        A frame-wide looming in several column runs (a wall with a gap) replaces the tracked
        looming box that spans it, gap included: the gap is the way out.
        """
        threats = tuple(inp.threats)
        if not extra:
            return threats
        if len(extra) == 1:
            return threats if any(t.source == "looming" and t.in_corridor for t in threats) else (*threats, *extra)
        region = inp.looming.region if inp.looming is not None else None
        kept = tuple(t for t in threats if not (t.source == "looming" and region is not None and _iou(t.box, region) > 0.5))
        return (*kept, *extra)

    def _remember(self, inp: PlannerInput, looming: tuple[Threat, ...], now_s: float) -> None:
        """Move the near-field memory with the vehicle and give it this frame's looming surfaces.

        ``looming``: the frame-wide looming's column runs and the tracked looming obstacles; the memory keeps
        only wide ones (``near_field.min_width_deg``): a small looming box is often a moving
        object (a kite, a dog running at the camera), for which ``ttc * own speed`` is no
        distance, and the tracker holds such objects itself.
        """
        tel = inp.telemetry
        forward, lateral = self._own_velocity(inp)
        yaw = math.nan if tel is None else float(tel.yaw_deg)
        width = inp.camera.width
        sightings = [Sighting(float(inp.camera.bearing_deg(t.box[0])), float(inp.camera.bearing_deg(t.box[2])), float(t.ttc_s),
                              left_edge=t.box[0] <= 1.0, right_edge=t.box[2] >= width - 2.0)
                     for t in looming]
        speed = self._travel_speed(inp, math.hypot(forward, lateral))
        s = self.settings
        near = without = inp.nearness
        if near is not None and near.valid and (s.nearness_skip_moving or s.near_field.parallax_check):
            without = self._without_movers(near, inp)  # a moving object's parallax is not its distance
        sightings += self._parallax_sightings(without if s.nearness_skip_moving else near, speed)
        # the memory reads the nearness only with its parallax check on, and then without the movers
        self.memory.update(now_s, forward_mps=forward, lateral_mps=lateral, yaw_deg=yaw,
                           yaw_rate_dps=self._velocity[3], sightings=sightings, nearness=without, speed_mps=speed)

    @staticmethod
    def _travel_speed(inp: PlannerInput, horizontal_mps: float) -> float:
        """The speed that turns nearness times into metres: ``horizontal_mps`` with the reported climb rate."""
        tel = inp.telemetry
        if tel is not None and math.isfinite(tel.vertical_mps):
            return math.hypot(horizontal_mps, float(tel.vertical_mps))
        return horizontal_mps

    def _parallax_sightings(self, near: Nearness | None, speed_mps: float) -> list[Sighting]:
        """The runs of ``near`` (the frame's nearness, without the movers' bins with
        ``nearness_skip_moving``) nearer than ``nearness_max_m`` at ``speed_mps``, as sightings with their depth."""
        s = self.settings
        if near is None or not near.valid or s.nearness_max_m <= 0.0 or speed_mps <= 0.0:
            self._near_runs = []
            return []
        runs = [(left, right, tau) for left, right, tau in near.runs(s.nearness_max_m / speed_mps)
                if right - left >= s.nearness_min_width_deg]
        streaks = [1 + max((n for l0, r0, n in self._near_runs if left < r0 and right > l0), default=0)
                   for left, right, _ in runs]
        self._near_runs = [(left, right, n) for (left, right, _), n in zip(runs, streaks)]
        out = []
        for (left, right, tau), n in zip(runs, streaks):
            if n < s.nearness_frames:
                continue
            mid = math.radians(0.5 * (left + right))
            out.append(Sighting(left, right, math.nan, left_edge=left <= float(near.edges_deg[0]),
                                right_edge=right >= float(near.edges_deg[-1]), depth_m=tau * speed_mps * math.cos(mid)))
        return out

    @staticmethod
    def _without_movers(near: Nearness, inp: PlannerInput) -> Nearness:
        """``near`` with the bins whose middle lies inside a moving object's box read far (and
        out of reach: they say nothing about what is there)."""
        mids = 0.5 * (near.edges_deg[:-1] + near.edges_deg[1:])
        tau = near.tau_s.copy()
        reach = None if near.reach_s is None else near.reach_s.copy()
        for t in inp.threats:
            if t.source == "track":
                left, right = (float(inp.camera.bearing_deg(x)) for x in (t.box[0], t.box[2]))
                inside = (mids >= left) & (mids <= right)
                tau[inside] = math.inf
                if reach is not None:
                    reach[inside] = 0.0
        return Nearness(tau, near.edges_deg, near.valid, near.why, reach_s=reach)

    def _decide(self, inp: PlannerInput, threats: tuple[Threat, ...], now_s: float) -> _Target:
        """The target for this frame, its forward speed capped while a corridor threat is near
        (or the frame-wide looming reads near, or did within ``caution_hold_s``)."""
        s = self.settings
        target = self._choose(inp, threats, now_s)
        near = [t.ttc_s for t in threats if t.in_corridor and math.isfinite(t.ttc_s) and t.ttc_s < s.caution_ttc_s]
        lo = inp.looming
        if (s.looming_caution_confidence < 1.0 and lo is not None and lo.valid and math.isfinite(lo.ttc_s)
                and lo.ttc_s < s.caution_ttc_s and lo.confidence >= s.looming_caution_confidence):
            near.append(float(lo.ttc_s))
        if near:
            cap = s.caution_speed_mps
            if s.caution_keep_ttc:
                cap = min(cap, max(0.0, self._own_velocity(inp)[0]) * min(near) / s.caution_ttc_s)
            self._caution = (now_s + s.caution_hold_s, min(near), cap)
        until, ttc, cap = self._caution
        if near or now_s < until:
            why = f"ttc {ttc:.2f} s < {s.caution_ttc_s:.2f} s" + ("" if near else f" {now_s - until + s.caution_hold_s:.2f} s ago")
            target = replace(target, forward=min(target.forward, cap), forward_ceiling=cap,
                             reason=f"{target.reason}; caution: {why}, forward <= {cap:.2f} m/s")
        return target

    def _undeclared_near(self, inp: PlannerInput) -> tuple[Threat, ...]:
        """The undeclared frame-wide looming that reads near (``memory_looming_*``), once it has
        for ``memory_looming_frames`` frames in a row; else nothing."""
        s = self.settings
        speed = max(0.0, self._own_velocity(inp)[0])
        near = tuple(t for t in looming_threats(inp.looming, inp.camera, declared=False,
                                                min_confidence=s.memory_looming_confidence)
                     if t.ttc_s * speed < s.memory_looming_max_m and t.ttc_s <= s.memory_looming_max_ttc_s)
        self._near_streak = self._near_streak + 1 if near else 0
        return near if self._near_streak >= s.memory_looming_frames else ()

    def _own_velocity(self, inp: PlannerInput) -> tuple[float, float]:
        """The vehicle's forward and sideways speed: its telemetry's, else the last command's.

        A report quantised in ``velocity_step_mps`` steps is refined by the last command
        (:func:`~flowavoid.types.fuse_velocity`): a Tello creeping at 0.03 m/s reports 0.0, and
        the near-field memory would never see it close on a wall.  Forward, the refinement only
        ever adds speed: a commanded retreat that the report does not show is not believed (a
        drone told to back off may still be drifting on; the memory must not think it farther
        from the wall than it may be).
        """
        tel = inp.telemetry
        if tel is not None and math.isfinite(tel.forward_mps) and math.isfinite(tel.lateral_mps):
            step, forward = tel.velocity_step_mps, float(tel.forward_mps)
            return (max(forward, fuse_velocity(forward, self._velocity[0], step)),
                    fuse_velocity(float(tel.lateral_mps), self._velocity[1], step))
        return self._velocity[0], self._velocity[1]

    def _choose(self, inp: PlannerInput, threats: tuple[Threat, ...], now_s: float) -> _Target:
        s = self.settings
        urgency_kw = dict(ttc_horizon_s=s.ttc_horizon_s, unknown_ttc_urgency=s.unknown_ttc_urgency,
                          close_urgency=s.close_urgency, unknown_ttc_combine=s.unknown_ttc_combine)
        directions = self._directions(inp)
        costs = direction_costs(threats, {"forward": (0.0, 0.0), **directions}, sigma_deg=s.proximity_sigma_deg,
                                **urgency_kw)
        forward_cost = costs.pop("forward")
        scored = {name: c + (s.vertical_penalty if name in ("up", "down") else 0.0) for name, c in costs.items()}
        occupancy = float(inp.corridor_occupancy)
        occupied = occupancy >= s.occupied_frac
        self.debug = {"forward_cost": forward_cost, "costs": dict(costs), "escape": self._escape,
                      "corridor_occupancy": occupancy, "occupied": occupied, "remembered": len(self.memory.obstacles)}
        cost_text = " ".join(f"{k} {v:.2f}" for k, v in costs.items())
        if occupied:
            cost_text += f"; corridor {occupancy:.0%} occupied: no forward speed"

        imminent = [t for t in threats if t.in_corridor and math.isfinite(t.ttc_s) and t.ttc_s < s.brake_ttc_s]
        if imminent:
            worst = min(imminent, key=lambda t: t.ttc_s)
            self._escape = None
            return _Target(0.0, 0.0, 0.0, 0.0, CommandLabel.BRAKE,
                           f"brake: threat {worst.track_id} in corridor, ttc {worst.ttc_s:.2f} s < {s.brake_ttc_s:.2f} s")

        holding = self._escape is not None and now_s - self._escape_since_s < s.min_hold_s
        if forward_cost < s.clear_cost and not occupied and not (holding and self._escape in directions):
            self._escape = None
            return self._slide_target(inp, now_s) or self._forward(inp, forward_cost)

        if not scored or min(costs.values()) >= s.blocked_cost:
            self._escape = None
            low = min(costs.values()) if costs else math.inf
            return _Target(0.0, 0.0, 0.0, 0.0, CommandLabel.BRAKE,
                           f"brake: every direction blocked (lowest cost {low:.2f} >= {s.blocked_cost:.2f}; {cost_text})")

        best = min(scored, key=lambda k: (scored[k], k))
        current = self._escape
        if current in scored and costs[current] < s.blocked_cost:
            held_s = now_s - self._escape_since_s
            if best != current and held_s >= s.min_hold_s and scored[current] > scored[best] + s.switch_margin:
                choice, why = best, f"switch {current}->{best}"
            else:
                choice, why = current, "hold"
        else:
            choice, why = best, "escape" if current is None else f"switch {current}->{best} ({current} blocked)"
        if choice != current:
            self._escape = choice
            self._escape_since_s = now_s
        return self._escape_target(choice, f"{why}: forward cost {forward_cost:.2f}; {cost_text}",
                                   s.blocked_cost if occupied else forward_cost)

    def _forward(self, inp: PlannerInput, forward_cost: float) -> _Target:
        s = self.settings
        goal = 0.0 if inp.goal_bearing_deg is None else float(inp.goal_bearing_deg)
        if not math.isfinite(goal):
            goal = 0.0
        goal = (goal + 180.0) % 360.0 - 180.0
        yaw = max(-s.max_goal_yaw_rate_dps, min(s.max_goal_yaw_rate_dps, s.goal_yaw_gain_dps_per_deg * goal))
        forward = s.cruise_speed_mps * max(0.0, math.cos(math.radians(goal)))
        where = "straight" if inp.goal_bearing_deg is None else f"goal {goal:+.1f} deg"
        return _Target(forward, 0.0, 0.0, yaw, CommandLabel.FORWARD,
                       f"clear: forward cost {forward_cost:.2f} < {s.clear_cost:.2f}; {where}")

    def _slide_target(self, inp: PlannerInput, now_s: float) -> _Target | None:
        """A slide along the remembered obstacle that holds the way ahead (``memory_slide``), or None."""
        s = self.settings
        need = self.memory.passing(s.cruise_speed_mps, s.slide_below_mps) if s.memory_slide else None
        slide = self._slide
        if need is None:
            if slide is not None and now_s - slide.held_s > s.slide_forget_s:
                self._slide = None
            return None
        x, y, yaw = self.memory.pose
        if slide is None:
            left, right = need
            goal = inp.goal_bearing_deg
            if goal is not None and math.isfinite(goal) and abs(goal) >= s.slide_goal_deg:
                side = 1 if goal > 0.0 else -1  # toward the goal: a remembered segment ends where looming stopped, not where the obstacle does
            else:
                side = 1 if right < left else -1
            slide = _Slide(side, x, y, yaw, s.slide_leg_m, now_s)
        elif math.hypot(x - slide.x0, y - slide.y0) > slide.leg_m:
            slide = _Slide(-slide.side, x, y, yaw, 2.0 * slide.leg_m, now_s)
        else:
            slide = replace(slide, held_s=now_s)
        self._slide = slide
        turned = slide.side * ((yaw - slide.yaw0 + 180.0) % 360.0 - 180.0)
        yaw_rate = slide.side * s.escape_yaw_rate_dps if turned < s.slide_yaw_deg else 0.0
        label = CommandLabel.RIGHT if slide.side > 0 else CommandLabel.LEFT
        return _Target(s.escape_forward_speed_mps, slide.side * s.slide_lateral_mps, 0.0, yaw_rate, label,
                       f"slide {label.value.lower()}: a remembered obstacle holds the way ahead (passing it: left "
                       f"{need[0]:.2f} m, right {need[1]:.2f} m); leg {math.hypot(x - slide.x0, y - slide.y0):.1f} of "
                       f"{slide.leg_m:.1f} m")

    def _escape_target(self, name: str, reason: str, forward_cost: float = 0.0) -> _Target:
        s = self.settings
        # Keep moving forward while sidestepping only as far as the way ahead allows: nothing
        # once the forward direction itself is blocked (a wall across the course).
        ahead = max(0.0, 1.0 - forward_cost / s.blocked_cost)
        fwd = s.escape_forward_speed_mps * ahead
        if name == "left":
            return _Target(fwd, -s.escape_lateral_speed_mps, 0.0, -s.escape_yaw_rate_dps, CommandLabel.LEFT, reason)
        if name == "right":
            return _Target(fwd, s.escape_lateral_speed_mps, 0.0, s.escape_yaw_rate_dps, CommandLabel.RIGHT, reason)
        if name == "up":
            return _Target(fwd, 0.0, s.escape_vertical_speed_mps, 0.0, CommandLabel.UP, reason)
        return _Target(fwd, 0.0, -s.escape_vertical_speed_mps, 0.0, CommandLabel.DOWN, reason)

    # ------------------------------------------------------------------------------------
    def update(self, inp: PlannerInput) -> Command:
        s = self.settings
        now_s = float(inp.timestamp_s)
        if self._last_t is None:
            dt = DEFAULT_DT_S
        else:
            dt = now_s - self._last_t
            if dt < 0.0 or dt > s.max_dt_s:
                # The stream restarted or paused (the supervisor held the vehicle meanwhile): start
                # from hover again rather than from a stale speed.
                self._velocity = (0.0, 0.0, 0.0, 0.0)
                self._escape = None
                self._caution = (-math.inf, math.inf, math.inf)
                self._slide = None
                dt = DEFAULT_DT_S
        self._last_t = now_s
        frame_wide = looming_threats(inp.looming, inp.camera, min_confidence=s.looming_min_confidence)
        threats = self._threats(inp, frame_wide)
        seen = frame_wide
        if s.memory_looming_confidence < s.looming_min_confidence:
            near = self._undeclared_near(inp)  # every frame: its streak counts frames in a row
            seen = frame_wide or near
        self._remember(inp, (*(t for t in inp.threats if t.source == "looming"), *seen), now_s)
        target = self._decide(inp, threats, now_s)
        reason = target.reason
        scale = 1.0
        if inp.ego is not None and not inp.ego.valid:
            scale = s.untrusted_speed_factor
            reason += f"; ego-motion invalid ({inp.ego.reason or 'no reason'}): speeds x{scale:g}"
        goal = (target.forward * scale, target.lateral * scale, target.vertical * scale, target.yaw * scale)
        prev = self._velocity
        if target.label is CommandLabel.BRAKE or s.smoothing_tau_s == 0.0:
            smoothed = goal
        else:
            alpha = 1.0 - math.exp(-dt / s.smoothing_tau_s)
            smoothed = tuple(p + alpha * (g - p) for p, g in zip(prev, goal))
        out = tuple(
            rate_limit(p, v, dt, accel=s.max_accel_mps2, decel=s.max_decel_mps2) for p, v in zip(prev[:3], smoothed[:3])
        ) + (rate_limit(prev[3], smoothed[3], dt, accel=s.max_yaw_accel_dps2, decel=s.max_yaw_accel_dps2),)
        if out[0] > target.forward_ceiling:
            out = (target.forward_ceiling, *out[1:])
        forward, lateral, why = self.memory.limit(out[0], out[1])
        if why:
            out = (forward, lateral, *out[2:])
            reason += f"; {why}"
        lateral, why = view_limited_lateral(out[0], out[1], inp.camera, margin_deg=s.view_margin_deg,
                                            blind_mps=s.blind_lateral_mps)
        if why:
            out = (out[0], lateral, *out[2:])
            reason += f"; {why}"
        out = tuple(0.0 if abs(v) < 1e-9 else v for v in out)
        self._velocity = out  # type: ignore[assignment]
        self.debug["label"] = target.label.value
        self.debug["escape"] = self._escape
        return Command(forward_mps=out[0], lateral_mps=out[1], vertical_mps=out[2], yaw_rate_dps=out[3],
                       label=target.label, reason=reason)
