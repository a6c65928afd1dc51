"""The pre-flight check of the setpoint-loss parameters: the rule and its bookkeeping."""

from __future__ import annotations

import struct

import pytest

from companion.daemon.preflight import PreflightCheck, setpoint_loss_problem


def test_ardupilot_guid_timeout_above_the_limit_is_refused_naming_it() -> None:
    problem = setpoint_loss_problem("ardupilot", {"GUID_TIMEOUT": 3.0}, 1.0)
    assert problem is not None and problem.startswith("GUID_TIMEOUT is 3 s")
    assert "failsafe.max_setpoint_loss_s = 1 s" in problem
    assert setpoint_loss_problem("ardupilot", {"GUID_TIMEOUT": 1.0}, 1.0) is None


@pytest.mark.parametrize(
    ("values", "named"),
    [
        ({"COM_OF_LOSS_T": 2.0, "COM_OBL_RC_ACT": 5}, "COM_OF_LOSS_T is 2 s"),
        ({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0}, "COM_OBL_RC_ACT is 0 (Position mode)"),
        ({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 1}, "(Altitude mode)"),
        ({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 6}, "stops the motors"),
        ({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 9}, "not a PX4 offboard-loss action"),
    ],
)
def test_px4_refuses_a_long_loss_timeout_a_stick_action_or_motors_off(
    values: dict[str, float], named: str
) -> None:
    problem = setpoint_loss_problem("px4", values, 1.0)
    assert problem is not None and named in problem


@pytest.mark.parametrize("action", [3, 4, 5])
def test_px4_return_land_and_hold_pass(action: int) -> None:
    assert (
        setpoint_loss_problem("px4", {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": action}, 1.0) is None
    )


def test_the_check_asks_until_answered_then_judges() -> None:
    check = PreflightCheck("px4", 1.0, started_s=0.0)
    assert check.due(0.0) == ("COM_OF_LOSS_T", "COM_OBL_RC_ACT")
    assert check.due(0.4) == ()  # retried every retry_s only
    check.answer("COM_OF_LOSS_T", 1.0)
    assert not check.done and check.due(0.5) == ("COM_OBL_RC_ACT",)
    check.answer("SOMETHING_ELSE", 1.0)
    check.answer("COM_OBL_RC_ACT", 5.0)
    assert check.done and check.error == ""


def test_a_silent_autopilot_fails_the_check_naming_what_is_missing() -> None:
    check = PreflightCheck("ardupilot", 1.0, started_s=0.0)
    check.due(0.0)
    assert check.due(10.1) == ()
    assert check.done and "GUID_TIMEOUT" in check.error and "did not answer" in check.error


def test_no_limit_means_nothing_to_read() -> None:
    check = PreflightCheck("ardupilot", None, started_s=0.0)
    assert check.done and check.due(0.0) == () and check.error == ""


def test_a_non_finite_answer_fails() -> None:
    check = PreflightCheck("ardupilot", 1.0, started_s=0.0)
    check.answer("GUID_TIMEOUT", float("nan"))
    assert check.done and "not a number" in check.error


@pytest.mark.parametrize(
    ("autopilot", "name"), [("ardupilot", "GUID_TIMEOUT"), ("px4", "COM_OF_LOSS_T")]
)
def test_a_timeout_set_to_the_limit_passes_as_the_float32_it_arrives_as(
    autopilot: str, name: str
) -> None:
    # PARAM_VALUE carries a float32: 0.3 arrives as 0.30000001192 (ArduCopter SITL did so).
    wire = struct.unpack("<f", struct.pack("<f", 0.3))[0]
    assert wire > 0.3
    values = {name: wire, "COM_OBL_RC_ACT": 5.0}
    assert setpoint_loss_problem(autopilot, values, 0.3) is None
    above = struct.unpack("<f", struct.pack("<f", 0.31))[0]
    assert setpoint_loss_problem(autopilot, values | {name: above}, 0.3) is not None
