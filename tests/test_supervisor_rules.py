"""Each supervisor rule on its own: applied to one Decision, it decides, reshapes or passes."""

from __future__ import annotations

import math

import pytest

from flowavoid.avoidance.supervisor import (
    RULE_TABLE,
    RULES,
    AltitudeCeilingRule,
    AltitudeFloorRule,
    BatteryRule,
    Decision,
    EstopRule,
    GeofenceRule,
    LandingRule,
    LinkRule,
    MaxSpeedRule,
    SafetySupervisor,
    StaleVideoRule,
    SupervisorState,
    UntrustedRule,
    WaitingRule,
)
from flowavoid.types import Command, CommandLabel, EgoMotion, Telemetry

FWD = Command(forward_mps=0.5, label=CommandLabel.FORWARD, reason="clear")
FAST = Command(forward_mps=3.0, vertical_mps=2.0, yaw_rate_dps=300.0, label=CommandLabel.FORWARD)


def decision(command: Command | None = FWD, *, age: float = 0.05, now: float = 10.0, base: bool = True,
             **telemetry: object) -> Decision:
    d = Decision(command, command, now_s=now, frame_age_s=age, telemetry=Telemetry(**telemetry))  # type: ignore[arg-type]
    if base:
        d.base = command
    return d


def test_the_table_is_the_documented_order() -> None:
    assert tuple(r.name for r in RULE_TABLE) == RULES
    assert len(set(RULES)) == len(RULES)


def test_estop_rule_decides_land_or_stop() -> None:
    sup = SafetySupervisor()
    d = decision()
    EstopRule().apply(sup, d)
    assert d.final is None  # not triggered: passes
    sup.estop.trigger("test", "pressed")
    EstopRule().apply(sup, d)
    assert d.final is not None and d.final.command.label is CommandLabel.LAND and d.final.state is SupervisorState.ESTOP
    armed = SafetySupervisor(estop_action="stop", estop=sup.estop)
    armed.reset(armed=True)
    d2 = decision()
    EstopRule().apply(armed, d2)
    assert d2.final is not None and d2.final.command.label is CommandLabel.STOP


def test_landing_rule_keeps_a_latched_landing_and_passes_a_requested_one() -> None:
    sup = SafetySupervisor()
    d = decision(Command.land("time limit"))
    LandingRule().apply(sup, d)
    assert d.final is not None and d.final.command.reason == "time limit" and not d.final.interventions
    d2 = decision(FWD)
    LandingRule().apply(sup, d2)  # latched now
    assert d2.final is not None and d2.final.command.label is CommandLabel.LAND and d2.final.rules == ("landing",)
    d3 = decision(FWD)
    LandingRule().apply(SafetySupervisor(), d3)
    assert d3.final is None


@pytest.mark.parametrize(("battery", "lands"), [(15.0, True), (15.1, False), (math.nan, False)])
def test_battery_rule_threshold(battery: float, lands: bool) -> None:
    d = decision(battery_pct=battery)
    BatteryRule().apply(SafetySupervisor(battery_land_pct=15.0), d)
    assert (d.final is not None and d.final.command.label is CommandLabel.LAND) is lands


def test_stale_video_rule_hovers_then_lands() -> None:
    sup = SafetySupervisor(max_frame_age_s=0.5, land_after_stale_s=2.0)
    fresh = decision(age=0.5)
    StaleVideoRule().apply(sup, fresh)
    assert fresh.final is None
    stale = decision(age=1.0)
    StaleVideoRule().apply(sup, stale)
    assert stale.final is not None and stale.final.command.label is CommandLabel.HOVER
    old = decision(age=2.6)
    StaleVideoRule().apply(sup, old)
    assert old.final is not None and old.final.command.label is CommandLabel.LAND


def test_link_rule_hovers_on_a_warning_only() -> None:
    d = decision()
    LinkRule().apply(SafetySupervisor(), d)
    assert d.final is None
    d.link_warning = "3 video datagrams from 127.0.0.2"
    LinkRule().apply(SafetySupervisor(), d)
    assert d.final is not None and d.final.command.label is CommandLabel.HOVER and "127.0.0.2" in d.final.command.reason


def test_waiting_rule_hovers_without_any_command_and_sets_the_base_otherwise() -> None:
    d = decision(None, base=False)
    WaitingRule().apply(SafetySupervisor(), d)
    assert d.final is not None and d.final.rules == ("waiting",)
    d2 = decision(FWD, base=False)
    WaitingRule().apply(SafetySupervisor(), d2)
    assert d2.final is None and d2.base is FWD


def test_untrusted_rule_caps_then_hovers() -> None:
    sup = SafetySupervisor(untrusted_max_speed_mps=0.2, max_untrusted_s=1.0)
    sup.update(FWD, now_s=10.0, frame_age_s=0.05, ego=EgoMotion.invalid("test"))
    d = decision(now=10.5)
    UntrustedRule().apply(sup, d)
    assert d.final is None and d.base is not None and d.base.forward_mps == pytest.approx(0.2)
    d2 = decision(now=11.0)
    UntrustedRule().apply(sup, d2)
    assert d2.final is not None and d2.final.command.label is CommandLabel.HOVER


def test_geofence_rule_turns_an_outbound_command_back() -> None:
    sup = SafetySupervisor(geofence_radius_m=5.0, return_speed_mps=0.3)
    sup.reset(home_m=(0.0, 0.0, 0.0))
    d = decision(position_m=(6.0, 0.0, 1.0), yaw_deg=0.0)
    GeofenceRule().apply(sup, d)
    assert d.base is not None and d.base.forward_mps == pytest.approx(-0.3) and d.interventions[0].rule == "geofence"
    inside = decision(position_m=(1.0, 0.0, 1.0), yaw_deg=0.0)
    GeofenceRule().apply(sup, inside)
    assert inside.base is FWD and not inside.interventions


def test_altitude_rules() -> None:
    sup = SafetySupervisor(min_height_m=0.5, max_height_m=3.0, altitude_return_mps=0.3)
    low = decision(height_m=0.2, flying=True)
    AltitudeFloorRule().apply(sup, low)
    AltitudeCeilingRule().apply(sup, low)
    assert low.base is not None and low.base.vertical_mps == pytest.approx(0.3)
    assert [iv.rule for iv in low.interventions] == ["altitude_floor"]
    high = decision(height_m=3.5, flying=True)
    AltitudeFloorRule().apply(sup, high)
    AltitudeCeilingRule().apply(sup, high)
    assert high.base is not None and high.base.vertical_mps == pytest.approx(-0.3)
    landed = decision(height_m=0.0, flying=False)
    AltitudeFloorRule().apply(sup, landed)
    assert landed.base is FWD


def test_max_speed_rule_clamps_every_axis_and_leaves_a_hover_alone() -> None:
    sup = SafetySupervisor(max_horizontal_speed_mps=1.0, max_vertical_speed_mps=0.5, max_yaw_rate_dps=60.0)
    d = decision(FAST)
    MaxSpeedRule().apply(sup, d)
    assert d.base is not None
    assert (d.base.forward_mps, d.base.vertical_mps, d.base.yaw_rate_dps) == pytest.approx((1.0, 0.5, 60.0))
    hover = decision(Command.hover())
    MaxSpeedRule().apply(sup, hover)
    assert hover.base == Command.hover() and not hover.interventions


def test_update_passes_the_link_warning_through() -> None:
    sup = SafetySupervisor()
    out = sup.update(FWD, now_s=1.0, frame_age_s=0.05, link_warning="foreign datagrams")
    assert out.command.label is CommandLabel.HOVER and out.rules == ("link",)
    assert sup.update(FWD, now_s=1.1, frame_age_s=0.05).command.label is CommandLabel.FORWARD
