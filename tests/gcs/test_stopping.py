"""What Ctrl-C and SIGTERM do (gcs.stopping.StopSwitch): land first while vehicles are airborne."""

from __future__ import annotations

import signal

from gcs.stopping import StopSwitch


class _Runner:
    def __init__(self, airborne):
        self.airborne = list(airborne)
        self.stops = 0

    def airborne_now(self):
        return self.airborne

    def request_stop(self):
        self.stops += 1
        return self.airborne


def test_the_first_ctrl_c_lands_the_airborne_vehicles_and_says_so_the_second_exits():
    said = []
    switch = StopSwitch(said.append)
    switch.runner = runner = _Runner([1, 3])
    assert switch.on_signal(signal.SIGINT) is True  # keep running: landing
    assert runner.stops == 1 and "landing vehicle(s) 1, 3 before exiting" in said[-1]
    assert switch.on_signal(signal.SIGINT) is False  # exit now
    assert "vehicle(s) 1, 3 left airborne" in said[-1]
    assert switch.exit_status == 130


def test_nothing_airborne_or_no_flight_or_land_on_stop_off_exits_at_once():
    switch = StopSwitch(lambda text: None)
    assert switch.on_signal(signal.SIGTERM) is False and switch.exit_status == 143  # no flight yet
    switch = StopSwitch(lambda text: None)
    switch.runner = runner = _Runner([])
    assert switch.on_signal(signal.SIGINT) is False and runner.stops == 0
    switch = StopSwitch(lambda text: None, land_on_stop=False)
    switch.runner = runner = _Runner([2])
    assert switch.on_signal(signal.SIGINT) is False and runner.stops == 0
